"""The type stub ``_native.pyi`` against the compiled module: every name, every class member,
every signature (parameter names, kinds, defaults) and every TypedDict's keys as the module
really returns them."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path
from typing import Any

import pytest

import omniadrc
from omniadrc import _native as n
from omniadrc.scenario import apply_overrides, load_scenario, validate_scenario

STUB = Path(omniadrc.__file__).parent / "_native.pyi"
TREE = ast.parse(STUB.read_text())
#: Dunder methods a binding may define that the stub must then declare too.
DUNDERS = {"__len__", "__iter__", "__getitem__", "__contains__", "__call__"}


def _is_typed_dict(node: ast.ClassDef) -> bool:
    return any(isinstance(b, ast.Name) and b.id == "TypedDict" for b in node.bases)


def _top_level() -> dict[str, ast.AST]:
    out: dict[str, ast.AST] = {}
    for node in TREE.body:
        if isinstance(node, ast.FunctionDef | ast.ClassDef):
            out[node.name] = node
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            out[node.target.id] = node
    return out


DECLARED = _top_level()
CLASSES = {
    name: node for name, node in DECLARED.items()
    if isinstance(node, ast.ClassDef) and not _is_typed_dict(node)
}
TYPED_DICTS = {
    name: node for name, node in DECLARED.items()
    if isinstance(node, ast.ClassDef) and _is_typed_dict(node)
}
FUNCTIONS = {name: node for name, node in DECLARED.items() if isinstance(node, ast.FunctionDef)}


def _decorators(node: ast.FunctionDef) -> set[str]:
    return {d.id for d in node.decorator_list if isinstance(d, ast.Name)}


def _stub_params(node: ast.FunctionDef) -> list[tuple[str, str, Any]]:
    """(name, kind, default) per parameter; default is ``inspect.Parameter.empty``, ``...``
    (unspecified in the stub) or the literal."""
    a = node.args
    positional = a.posonlyargs + a.args
    defaults: list[Any] = [inspect.Parameter.empty] * (len(positional) - len(a.defaults))
    defaults += [_literal(d) for d in a.defaults]
    params = [(p.arg, "positional", d) for p, d in zip(positional, defaults, strict=True)]
    params += [
        (p.arg, "keyword", inspect.Parameter.empty if d is None else _literal(d))
        for p, d in zip(a.kwonlyargs, a.kw_defaults, strict=True)
    ]
    if params and params[0][0] in ("self", "cls") and "staticmethod" not in _decorators(node):
        params = params[1:]
    return params


def _literal(node: ast.expr) -> Any:
    try:
        return ast.literal_eval(node)
    except ValueError:
        return ...


def _native_params(obj: Any) -> list[tuple[str, str, Any]]:
    sig = inspect.signature(obj)
    out = []
    for p in sig.parameters.values():
        if p.name in ("self", "cls", "$self", "$cls"):
            continue
        kind = "keyword" if p.kind is inspect.Parameter.KEYWORD_ONLY else "positional"
        out.append((p.name, kind, p.default))
    return out


def _assert_same_signature(where: str, stub: ast.FunctionDef, native: Any) -> None:
    ours, theirs = _stub_params(stub), _native_params(native)
    assert [(p[0], p[1]) for p in ours] == [(p[0], p[1]) for p in theirs], where
    for (name, _, d_stub), (_, _, d_native) in zip(ours, theirs, strict=True):
        has_stub = d_stub is not inspect.Parameter.empty
        has_native = d_native is not inspect.Parameter.empty
        assert has_stub == has_native, f"{where}: default of {name}"
        if has_stub and d_stub is not ... and d_native is not ...:
            assert d_stub == d_native, f"{where}: default of {name}"


def test_every_exported_name_is_declared_and_every_declared_name_exists():
    exported = {name for name in dir(n) if not name.startswith("_")}
    declared_runtime = set(CLASSES) | set(FUNCTIONS) | {
        name for name, node in DECLARED.items() if isinstance(node, ast.AnnAssign)
    }
    declared_runtime.discard("__version__")
    assert exported - set(DECLARED) == set(), "exported but not in the stub"
    assert declared_runtime - exported == set(), "in the stub but not exported"
    assert (STUB.parent / "py.typed").is_file()


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_function_signatures_match(name):
    _assert_same_signature(name, FUNCTIONS[name], getattr(n, name))


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_class_members_and_signatures_match(name):
    cls = getattr(n, name)
    node = CLASSES[name]
    stub_members: dict[str, ast.AST] = {}
    for item in node.body:
        if isinstance(item, ast.FunctionDef):
            stub_members[item.name] = item
        elif isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name):
            stub_members[item.target.id] = item
    native_members = {
        m for m in vars(cls) if not m.startswith("_") or m in DUNDERS
    }
    declared = set(stub_members) - {"__init__", "__repr__"}
    assert native_members - declared == set(), f"{name}: members missing from the stub"
    assert declared - native_members == set(), f"{name}: stub members the class lacks"
    for member, item in stub_members.items():
        if member == "__init__":
            assert cls.__text_signature__ is not None, f"{name} has no constructor"
            _assert_same_signature(f"{name}()", item, cls)
            continue
        if member == "__repr__":
            continue
        raw = vars(cls)[member]
        if isinstance(item, ast.AnnAssign):
            assert not callable(raw), f"{name}.{member}"
            continue
        decorators = _decorators(item)
        if "property" in decorators:
            assert inspect.isdatadescriptor(raw), f"{name}.{member} is not a property"
        elif "staticmethod" in decorators:
            assert isinstance(raw, staticmethod), f"{name}.{member} is not static"
            _assert_same_signature(f"{name}.{member}", item, getattr(cls, member))
        else:
            assert callable(raw) and not isinstance(raw, staticmethod), f"{name}.{member}"
            if member not in DUNDERS:
                _assert_same_signature(f"{name}.{member}", item, getattr(cls, member))
    if "__init__" not in stub_members:
        assert cls.__text_signature__ is None, f"{name}() is constructible but undeclared"


def _keys(name: str) -> tuple[set[str], bool]:
    node = TYPED_DICTS[name]
    total = not any(
        k.arg == "total" and isinstance(k.value, ast.Constant) and k.value.value is False
        for k in node.keywords
    )
    keys = {
        item.target.id for item in node.body
        if isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name)
    }
    return keys, total


def _assert_keys(name: str, value: dict[str, Any]) -> None:
    keys, total = _keys(name)
    if total:
        assert set(value) == keys, name
    else:
        assert set(value) <= keys, name


def _sample_messages() -> dict[str, dict[str, Any]]:
    """One real decoded message of each kind (encoded, then decoded by the core)."""
    config = {
        "delay_samples": 40, "extended_states": 5, "discretization": "exact",
        "controller": "proposed", "predictor_stages": 0, "sample_time": 0.005,
        "damping": 1.0, "natural_frequency": 2.0, "extra_pole": 20.0,
        "tracking_gain": [1.0, 1.0, 1.0], "max_vx": 0.4, "max_vy": 0.4, "max_w": 3.5,
        "max_wheel_speed": 0.0, "wheel_radius": 0.03, "base_radius": 0.15,
        "wheel_angle": 0.5, "speed_kp": 0.0, "speed_ki": 0.0, "speed_ff": 0.1,
        "telemetry_divider": 1,
        "delay_estimation": None,
        "stage_gain": [3.0, 3.0, 3.0], "error_prediction": "exponential", "blend_start": None,
        "command_filter": 0.0,
        "predictor": {"terms": [6, 6, 6], "filter_bandwidth": [0.0, 0.0, 0.0],
                      "outer_bandwidth": [0.0, 0.0, 0.0], "oscillator": 0.0},
    }
    host = {
        "PoseMessage": {"type": "pose", "seq": 1, "host_time_us": 2, "x": 0.0, "y": 0.0,
                        "psi": 0.0, "valid": True},
        "HeartbeatMessage": {"type": "heartbeat", "seq": 3, "host_time_us": 7},
        "HelloMessage": {"type": "hello", "host_nonce": 2**64 - 1, "virtual_time": True},
        "StatusRequestMessage": {"type": "status_request", "seq": 9},
        "CommandMessage": {"type": "arm", "cmd_seq": 1},
        "SetConfigMessage": {"type": "set_config", "cmd_seq": 2, "config": config},
        "StartTrajectoryMessage": {
            "type": "start_trajectory", "cmd_seq": 3, "start_time_us": 0,
            "trajectory": {"kind": "paper_experiment"}, "initial_estimate": None,
        },
    }
    board = {
        "Telemetry": {
            "type": "telemetry", "pose_seq": 1, "step": 0, "board_time_us": 5,
            "estimate": [0.0] * 3, "predicted_disturbance": [0.0] * 3,
            "command_unsaturated": [0.0] * 3, "command": [0.0] * 3, "applied": [0.0] * 3,
            "wheel_speeds": [0.0] * 3, "state_flags": n.STATE_FLAGS["armed"],
            "counters": {"crc_errors": 0, "decode_errors": 0, "rejected_poses": 0,
                         "stale_poses": 0, "dropped_bytes": 0, "tx_dropped": 3,
                         "unauthenticated_frames": 2},
            "step_cost": 0, "delay_estimate": 0.0, "delay_confidence": 0.0,
        },
        "SessionReply": {"type": "session", "host_nonce": 5, "boot_nonce": 2**63,
                         "accepted": False, "reason": "session_busy", "state_flags": 1,
                         "session": 1, "tag": 9},
        "StatusReport": {
            "type": "status", "seq": 4, "board_time_us": 10, "state_flags": 0,
            "session_nonce": 0, "boot_nonce": 77, "sessions": 2,
            "counters": {"crc_errors": 1, "decode_errors": 2, "rejected_poses": 3,
                         "stale_poses": 4, "dropped_bytes": 5, "tx_dropped": 6,
                         "unauthenticated_frames": 7},
            "last_safety_event": {"kind": "disarm", "since_valid_us": 148000},
        },
        "HeartbeatEcho": {"type": "heartbeat_echo", "seq": 3, "board_time_us": 9,
                          "state_flags": 0},
        "Ack": {"type": "ack", "cmd_seq": 1, "accepted": True, "reason": "ok"},
    }
    out = {k: n.decode_host(n.encode_host(v)) for k, v in host.items()}
    out.update({k: n.decode_board(n.encode_board(v)) for k, v in board.items()})
    out["BoardConfig"] = out["SetConfigMessage"]["config"]
    estimating = n.board_setup(apply_overrides(
        load_scenario("paper-experiment"), estimate_delay=True, tau_guess=0.2))["config"]
    estimating = n.decode_host(n.encode_host(
        {"type": "set_config", "cmd_seq": 3, "config": estimating}))["config"]
    out["WireDelayEstimation"] = estimating["delay_estimation"]
    lab = n.board_setup(load_scenario("lab-disturbed"))["config"]
    lab = n.decode_host(n.encode_host({"type": "set_config", "cmd_seq": 4, "config": lab}))
    out["WirePredictor"] = lab["config"]["predictor"]
    out["WireBlendStart"] = lab["config"]["blend_start"]
    out["TelemetryCounters"] = out["Telemetry"]["counters"]
    out["SafetyEvent"] = out["StatusReport"]["last_safety_event"]
    decoder = n.FrameDecoder("board")
    frame = bytearray(n.encode_board(board["Ack"]))
    frame[2] ^= 0xFF
    (record,) = decoder.feed(bytes(frame))
    out["DecodeErrorRecord"] = record
    return out


def test_typed_dicts_have_the_keys_the_module_returns():
    sc = validate_scenario(apply_overrides(load_scenario("paper-experiment"), duration=1))
    run = n.simulate(sc)
    world = n.SimWorld(sc)
    values: dict[str, Any] = {
        "Metrics": run["metrics"],
        "AxisValues": run["metrics"]["rmse"],
        "GainDesign": n.design_observer_gains(5, 1.0, 2.0, 20.0, ts=0.005),
        "DelaySearchResult": n.largest_tracked_delay(
            sc, "proposed", {"kind": "grid", "delays": [0.0]}
        ),
        "DelayEstimateMetrics": n.simulate(
            apply_overrides(sc, estimate_delay=True, tau=0.2, tau_guess=0.1)
        )["metrics"]["delay_estimate"],
        **_sample_messages(),
    }
    assert world.metrics().keys() == run["metrics"].keys()
    assert set(values) == set(TYPED_DICTS), "a TypedDict of the stub is not checked here"
    for name, value in values.items():
        _assert_keys(name, value)
    assert n.state_flag_names(values["Telemetry"]["state_flags"]) == ["armed"]

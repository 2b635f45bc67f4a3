"""``stream --source replay``: which file is replayed and which is written."""

from __future__ import annotations

import argparse

import pytest

from omniadrc.link.cli import _replay_log_arguments


def ns(**kw):
    base = {"source": "replay", "replay": None, "log": None}
    base.update(kw)
    return argparse.Namespace(**base)


def test_log_names_the_recorded_log_when_replaying(tmp_path):
    recorded = tmp_path / "run.jsonl"
    args = ns(log=str(recorded))
    _replay_log_arguments(args)
    # The spelling `--source replay --log FILE` reads FILE and never writes to it.
    assert args.replay == str(recorded) and args.log is None


def test_replay_with_a_separate_session_log(tmp_path):
    args = ns(replay=str(tmp_path / "a.jsonl"), log=str(tmp_path / "b.jsonl"))
    _replay_log_arguments(args)
    assert args.replay.endswith("a.jsonl") and args.log.endswith("b.jsonl")


def test_overwriting_the_replayed_log_is_refused(tmp_path):
    path = tmp_path / "a.jsonl"
    args = ns(replay=str(path), log=str(tmp_path / "." / "a.jsonl"))
    with pytest.raises(ValueError, match="being replayed"):
        _replay_log_arguments(args)


def test_other_sources_keep_their_log(tmp_path):
    args = ns(source="sim", log=str(tmp_path / "x.jsonl"))
    _replay_log_arguments(args)
    assert args.log.endswith("x.jsonl") and args.replay is None

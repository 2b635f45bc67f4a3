"""Print the extended state observer gains for (p, ζ, ω_n, p_d).

The gains are ordered from the gain on the pose estimate ``l_ξ`` to the gain on the last
extended state ``l_(p-1)``: the coefficients s^p … s^0 of
``(s² + 2ζω_n s + ω_n²)(s + p_d)^(p−1)``. With ``--ts`` the discrete-time gains of the chosen
discretisation are printed too.
"""

from __future__ import annotations

import argparse
import json

from omniadrc import _native

NAME = "gains"
HELP = "print the observer gains (continuous, poles, and discrete with --ts)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``omniadrc gains``."""
    parser.add_argument(
        "--order", "-p", type=int, required=True, metavar="P",
        help="number of extended states per axis, p (1 … 6)",
    )
    parser.add_argument(
        "--zeta", type=float, required=True, metavar="Z", help="damping ratio ζ (> 0)"
    )
    parser.add_argument(
        "--wn", type=float, required=True, metavar="W", help="natural frequency ω_n, rad/s (> 0)"
    )
    parser.add_argument(
        "--pd", type=float, required=True, metavar="PD",
        help="repeated real pole p_d, rad/s (> 0)",
    )
    parser.add_argument(
        "--ts", type=float, default=None, metavar="TS",
        help="sample time in seconds: also print the discrete-time gains",
    )
    parser.add_argument(
        "--discretization", choices=("exact", "euler"), default="exact",
        help="discretisation of the observer for --ts (default: exact)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    """Design the gains in the native core and print them."""
    design = _native.design_observer_gains(
        args.order, args.zeta, args.wn, args.pd, ts=args.ts, discretization=args.discretization
    )
    out: dict[str, object] = {
        "continuous": [float(g) for g in design["continuous"]],
        "poles": [[float(re), float(im)] for re, im in design["poles"]],
    }
    if args.ts is not None:
        out["discrete"] = [float(g) for g in design["discrete"]]
    if args.json:
        print(json.dumps(out))
        return 0
    names = ["l_xi"] + [f"l_{i}" for i in range(args.order)]
    print(
        f"observer p={args.order}  zeta={args.zeta:g}  wn={args.wn:g} rad/s  "
        f"pd={args.pd:g} rad/s"
    )
    header = f"{'gain':<6} {'continuous':>18}"
    if args.ts is not None:
        label = f"discrete ({args.discretization}, Ts={args.ts:g})"
        header += f" {label:>32}"
    print(header)
    for i, name in enumerate(names):
        line = f"{name:<6} {out['continuous'][i]:>18.10g}"
        if args.ts is not None:
            line += f" {out['discrete'][i]:>32.10g}"
        print(line)
    print("continuous error poles:")
    for re, im in out["poles"]:
        sign = "+" if im >= 0 else "-"
        print(f"  {re:.6g} {sign} {abs(im):.6g}j")
    return 0

"""The main job of ``make demo``: the paper's reproduction, and the headline delay table.

Runs ``omniadrc reproduce`` into ``OUT/reproduce`` (Figures 3-4, experiment figures, Tables 1-3
with the paper's numbers), then the search for the largest delay each controller tracks on the
realistic experiment (``paper-experiment-disturbed``) into ``OUT/delays``, and prints where
everything is.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from omniadrc.commands import reproduce, sweep

NAME = "demo"
HELP = "reproduce the paper in simulation and print the largest tracked delay per controller"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``omniadrc demo``."""
    parser.add_argument(
        "--out", default="out/demo", metavar="DIR", help="output directory (default out/demo)"
    )
    parser.add_argument("--quick", action="store_true", help="shortened runs (for CI)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Run the reproduction and the delay search."""
    out = Path(args.out)
    rep = argparse.Namespace(
        out=str(out / "reproduce"), quick=args.quick, no_progress=args.no_progress
    )
    reproduce.run(rep)
    parser = argparse.ArgumentParser()
    sweep.add_arguments(parser)
    sweep_args = parser.parse_args(
        ["--scenario", "paper-experiment-disturbed", "--tau", "0,0.1,0.2,0.3",
         "--out", str(out / "delays"), "--max-delay", "1.5", "--tolerance", "0.01"]
        + (["--duration", str(reproduce.QUICK_DURATION)] if args.quick else [])
    )
    sweep.run(sweep_args)
    print(f"\ndemo: figures and tables in {out / 'reproduce'}/ (start with README.md),"
          f" delay table in {out / 'delays'}/largest_tracked_delay.md")
    return 0

"""The arguments of the check subcommands (registered in ``cli.py``; argparse only, so that
``--help`` stays light). A value left out comes from the profile's ``checks`` settings."""

from __future__ import annotations


def _out(p) -> None:
    p.add_argument("--out", required=True, help="JSON file to write")


def visibility(p) -> None:
    _out(p)
    p.add_argument("--scenes", type=int, default=None, help="probe training scenes (default: the profile's checks)")
    p.add_argument("--heldout", type=int, default=None, help="held-out scenes (default: the profile's checks)")
    p.add_argument("--epochs", type=int, default=None, help="probe epochs (default: the profile's checks)")
    p.add_argument("--size", type=int, default=None, help="image size (default: the profile's)")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--seed", type=int, default=0, help="probe seed (the scenes: the profile's data seed)")
    p.add_argument("--tower", default=None, metavar="DIR",
                   help="probe the token features a VLM's projector reads from this tower (a "
                        "pretrain-vision tower folder or a VLM model folder), not the pixels")


def stated_facts(p) -> None:
    _out(p)
    p.add_argument("--n-train", type=int, default=None, help="training scenes (default: the profile's)")
    p.add_argument("--n-val", type=int, default=None, help="validation scenes (default: the profile's)")
    p.add_argument("--big", type=int, nargs="?", const=4000, default=None,
                   help="also fit the classifiers on this many training scenes (default 4000)")
    p.add_argument("--samples", type=int, default=None,
                   help="twins per validation scene of the determinacy check (0: skip; default: the profile's)")


def predictions(p) -> None:
    p.add_argument("predictions", nargs="+", help="predictions.jsonl of multi-turn evaluations")
    _out(p)

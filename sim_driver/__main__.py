"""`python -m sim_driver`: the simulator process, on its own sections of a config file.

    python -m sim_driver [--config config.yaml] [--set sim.seed=3 ...] [--scene S] [--seed N]
                         [--mode lockstep|realtime] [--namespace NS]

Reads only the `robot`, `zenoh` and `sim` sections (sim_driver/config.py); prints `ready {json}`
once it publishes (sim_driver/README.md). `clickbot sim` runs the same node from the CLI.
"""
from __future__ import annotations

import argparse
import logging
import sys

from drivers.config import ConfigError
from sim_driver import node
from sim_driver.config import load_node_config


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_driver", description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=None, help="config file (default: the project's config.yaml)")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    parser.add_argument("--log-level", default="INFO")
    parser.add_argument("--scene", default=None)
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--mode", choices=["lockstep", "realtime", "stepped"], default=None)
    parser.add_argument("--namespace", default=None)
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        cfg = load_node_config(args.config, args.set)
    except ConfigError as exc:
        print(f"sim_driver: bad configuration\n{exc}", file=sys.stderr)
        return 2
    return node.main(args, cfg)


if __name__ == "__main__":
    sys.exit(main())

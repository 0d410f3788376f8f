"""`icoil perceive`: the perception node (BEV g, detector h, tracker) on the key space."""

from __future__ import annotations

import argparse
import logging

log = logging.getLogger(__name__)


def main(argv: list[str] | None = None) -> int:
    """Run the perception node (BEV g, detector h, tracker) on a namespace's cameras."""
    from keyspace.cli import StopFlag, add_log_args, add_zenoh_args, session_config, setup_logging

    p = argparse.ArgumentParser(prog="icoil perceive", description=__doc__.splitlines()[0])
    p.add_argument("--ns", default="/twin", help="vehicle namespace (default /twin)")
    p.add_argument("--duration", type=float, metavar="S", help="exit after S seconds (default: until interrupted)")
    add_zenoh_args(p)
    add_log_args(p)
    args = p.parse_args(argv)
    setup_logging(args)

    from keyspace.node import Node

    from .node import PerceptionNode, PerceptionNodeConfig

    stop = StopFlag()
    with Node("perception", args.ns, config=session_config(args)) as node, \
            PerceptionNode(node, PerceptionNodeConfig(namespace=args.ns)) as perception:
        log.info("perceive: running on %s", args.ns)
        stop.wait(args.duration)
        log.info("perceive: %s", perception.counts)
    return 0

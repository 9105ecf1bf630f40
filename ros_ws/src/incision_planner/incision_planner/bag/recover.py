"""``python -m incision_planner.bag.recover BAG [-o OUT]``: rebuild a complete bag from a killed recording.

A planner killed with SIGKILL (or a power cut) leaves a bag directory whose ``.mcap`` has no summary or footer:
``ros2 bag play``, Foxglove and rosbags refuse it. Every chunk the writer completed is on disk (the file is
written unbuffered; chunks close at 1 MB, every second, and after each scene message), so this keeps each
complete, CRC-checked chunk and drops only the torn tail. The source is left untouched; the repaired bag goes
to ``OUT`` (default ``<BAG>_recovered`` beside it). No ROS installation is needed.
"""

from __future__ import annotations

import argparse
import sys

from .errors import BagError
from .reader import recover


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m incision_planner.bag.recover", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bag", help="the damaged bag directory (or its .mcap file)")
    parser.add_argument("-o", "--output", help="the repaired bag directory (default: <bag>_recovered)")
    parser.add_argument("--compression", default="zstd", choices=("zstd", "lz4", "none"))
    args = parser.parse_args(argv)
    try:
        report = recover(args.bag, args.output, compression=args.compression)
    except BagError as error:
        print(f"recover: {error}", file=sys.stderr)
        return 1
    state = "was complete" if report.source_complete else f"{report.bytes_discarded} torn bytes dropped"
    print(f"{report.output}: {report.message_count} messages from {report.chunks_recovered} complete chunk(s) "
          f"({state}; {report.chunks_corrupt} corrupt chunk(s), {report.messages_without_channel} message(s) "
          f"without a channel skipped)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

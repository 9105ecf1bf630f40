#!/usr/bin/env python3
"""Run a program with the words of one string appended: make's PLAN_ARGS, CLIENT_ARGS and SCENE_BUILD_ARGS.

The string is split as the shell splits words (quotes honoured) but never run by a shell, so a `;`, `|` or `$`
in it reaches the program: `make plan PLAN_ARGS="--bases=0.02,0,0;0,-0.03,0.01"`.
    usage: scripts/run_args.py ARGS PROGRAM [ARG...]
"""

from __future__ import annotations

import os
import shlex
import sys


def main(argv: list[str]) -> None:
    if len(argv) < 2:
        sys.exit("usage: scripts/run_args.py ARGS PROGRAM [ARG...]")
    words, command = argv[0], argv[1:]
    os.execvp(command[0], [*command, *shlex.split(words)])


if __name__ == "__main__":
    main(sys.argv[1:])

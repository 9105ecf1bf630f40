"""Command-line entry points: the offline plan, re-scoring a bag, the plan client, the local graph and its benchmark.

Apps sit on top: they use ros/, bag/, report/ and core/; nothing below imports them.
"""

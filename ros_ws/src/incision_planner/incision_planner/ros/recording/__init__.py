"""The planner's recorder: :mod:`.node` (the recorder node, a process of its own), :mod:`.process` (the planner's
side: starting and stopping that process, its service's name) and :mod:`.report` (a recorded plan's report)."""

"""The command-line tools built on the rest: sim, bench, sweep, identify, goal, in-process harnesses."""

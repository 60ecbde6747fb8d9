"""Visual outputs of a log: a Rerun recording, a Foxglove-ready MCAP and a paper-style figure.

Visualization reads a finished (or truncated) log and never runs inside the engine
loop; ``timeline`` folds the log once and the three writers translate its snapshots.
"""

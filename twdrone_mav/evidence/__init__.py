"""What a run leaves behind and what reads it: the cycle record, MCAP log, Foxglove, replay, plots, figures."""

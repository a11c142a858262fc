"""The memory a run folder takes read whole (reader.read_run), against the streamed replay's.

    .venv/bin/python benchmarks/read_whole_peak.py RUN_FOLDER

Prints the records read, the seconds, and this process's peak RSS (getrusage: Linux kB). The
streamed replay's own peak is in benchmarks/long_run.py's result.json (replay.max_rss_mb).
"""
import resource
import sys
import time

from twdrone_mav.evidence.reader import read_run

t = time.monotonic()
run = read_run(sys.argv[1])
print(len(run.records), "records read whole in", round(time.monotonic() - t, 1), "s; peak RSS",
      round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024), "MB")

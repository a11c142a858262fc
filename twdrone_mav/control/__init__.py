"""The companion's control loop, goals at run time and one run from start to summary."""

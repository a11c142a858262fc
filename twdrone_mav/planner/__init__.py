"""The MPPI planner: kernels, temperature, smoothing, the auxiliary prior, references, guide, oracle."""

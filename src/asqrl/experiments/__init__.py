"""Running the paper's simulated experiments: configurations, tuning, runner, figures."""

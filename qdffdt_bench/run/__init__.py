"""Running a run: the API, the trainer, evaluation, the plan, sweeps, loggers and scores."""

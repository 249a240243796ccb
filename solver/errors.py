"""The solver's one exception type: its message is meant for the user who gave the input."""


class SolverError(ValueError):
    """Bad input to the solver (empty cluster, unknown joint, NaN target, ...)."""

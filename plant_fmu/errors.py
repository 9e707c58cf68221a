"""The one exception type of plant_fmu."""


class FMUError(Exception):
    """One clear line: names the file and the variable."""


class NonFiniteOutput(FMUError):
    """An output the FMU returned is NaN or inf (a run calls that a divergence)."""

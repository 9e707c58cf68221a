"""The one exception type of plant_fmu."""


class FMUError(Exception):
    """One clear line: names the file and the variable."""

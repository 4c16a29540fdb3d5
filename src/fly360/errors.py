"""User-facing errors: raised for bad input (files, sizes, values) and printed by the CLI without a traceback."""


class Fly360Error(ValueError):
    """Bad input named clearly: what is wrong and where (file, entry, field)."""

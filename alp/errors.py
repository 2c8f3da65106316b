"""Errors a user causes (bad name, key, value or file). The CLI prints them as one line."""


class UserError(ValueError):
    """A bad input; its message names the bad value and what would be valid."""

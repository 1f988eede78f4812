"""The one exception root for errors caused by the user's input (files, ports, options).

The command line prints these as one clear line and exits non-zero; anything
else is a bug and keeps its traceback.
"""


class NxtwayError(Exception):
    """A problem with what the user gave us, stated so that they can fix it."""


class ConfigError(NxtwayError, ValueError):
    """A bad parameter, scenario or settings value; the message names the key."""

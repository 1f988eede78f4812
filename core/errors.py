"""The one exception root for errors caused by the user's input (files, ports, options), and the check of an input file.

The command line prints these as one clear line and exits non-zero; anything
else is a bug and keeps its traceback.
"""


import os
import stat

_KINDS = ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


class NxtwayError(Exception):
    """A problem with what the user gave us, stated so that they can fix it; the command exits with `exit_code`."""

    exit_code = 2


class ConfigError(NxtwayError, ValueError):
    """A bad parameter, scenario or settings value; the message names the key."""


def require_regular_file(path: str | os.PathLike, what: str) -> None:
    """NxtwayError unless `path` is a regular file: reading a FIFO or a device as an input would wait forever."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return  # the caller's own open names a missing or unreadable file
    if not stat.S_ISREG(mode):
        kind = next((name for test, name in _KINDS if test(mode)), "not a regular file")
        raise NxtwayError(f"{os.fspath(path)}: {what} must be a regular file, this is {kind}")


def refuse_output_over_input(output: str | os.PathLike, inputs: dict[str | os.PathLike, str], option: str) -> None:
    """NxtwayError if `output` is one of `inputs` ({path: what it is}) by identity: same device and inode
    (a hard link, a symlink, another spelling)."""
    for path, what in inputs.items():
        try:
            same = os.path.samefile(output, path)
        except OSError:
            continue  # the output does not exist yet (or the input does not): nothing to destroy
        if same:
            raise NxtwayError(f"{option} {os.fspath(output)}: that is {what} ({os.fspath(path)}, the same file); choose another file")

"""The exception types the command line turns into one-line messages."""


class LipcapError(Exception):
    """An error caused by the user's input or files, not by a bug.

    The message is a single sentence that says what is wrong and where
    (a file, a line, a frame). The command line prints it without a
    traceback and exits with status 1 (the data or the work failed).
    """

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


class UsageError(LipcapError):
    """A command line that cannot run as given: exit status 2, as for argparse's own errors.

    A :class:`LipcapError` whose message begins with the option it is
    about (``--frames 5:2: empty range ...``) is a usage error too.
    """


def exit_status(error: LipcapError) -> int:
    """2 for a usage error, 1 for bad data or failed work."""
    usage = isinstance(error, UsageError) or str(error).startswith(("-", "usage:", "lipcap "))
    return 2 if usage else 1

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
    """A command line that cannot run as given (an option's value or a combination of options):
    exit status 2, as for argparse's own errors. Bad data in a file an option names is a
    :class:`LipcapError` (status 1).
    """


def exit_status(error: LipcapError) -> int:
    """2 for a usage error, 1 for bad data or failed work."""
    return 2 if isinstance(error, UsageError) else 1

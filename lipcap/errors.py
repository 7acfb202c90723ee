"""The one exception type the command line turns into a one-line message."""


class LipcapError(Exception):
    """An error caused by the user's input or files, not by a bug.

    The message is a single sentence that says what is wrong and where
    (a file, a line, a frame). The command line prints it without a
    traceback and exits with status 2.
    """

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))

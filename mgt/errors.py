"""The project's error kinds: every failure a user can cause is one of these (or ValueError / OSError).

``mgt`` commands catch them and print one line naming the file or argument (no traceback). Light on
purpose (no imports), so the CLI can catch them without loading torch.
"""


class MgtError(Exception):
    """Base class of the project's own errors."""


class CheckpointError(MgtError, ValueError):
    """A checkpoint or weights file that cannot be used: unsafe, unreadable, corrupt or of another model."""


class TrainingError(MgtError, RuntimeError):
    """Training stopped: a non-finite loss, gradient or validation value (the message names the step)."""

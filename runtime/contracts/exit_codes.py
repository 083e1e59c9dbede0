"""How a cogact-run session ended, as its process exit code."""

import enum


class ExitCode(enum.IntEnum):
    TASK_DONE = 0  # the sim task succeeded, or --duration elapsed with no fault
    RUNTIME_ERROR = 1  # a driver / camera / policy failure that stopped the session (the arm braked first)
    BAD_CONFIG = 2  # bad robot YAML or command line; nothing was connected
    SAFETY_STOP = 3  # an e-stop latched during the run (even if it was reset and the task then done)
    TASK_FAILED = 4  # the sim task was not completed within --duration
    INTERRUPTED = 130  # Ctrl-C / SIGTERM: braked, held, disconnected

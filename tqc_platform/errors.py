"""The one base class of the project's bad-input errors, below `envs` and `tqc_jax` (it imports nothing).

Every entry point (`scripts/train.py`, `scripts/evaluate.py`, `python -m tqc_jax.experiments.grid`) reports an
`InputError` as one line on stderr and exits with status 2; any other exception is a bug and keeps its
traceback (exit status 1). Each module's own error class derives from it (`ConfigError`, `CLIError`,
`RunError`, `CheckpointError`, `LoggerError`, `BufferTooLargeError`, `PolicyError`, `EvalError`, ...). The Python
API raises `InputValueError` for a bad value and `InputTypeError` for an argument of the wrong type, so that a
caller catching ValueError / TypeError still catches them.
"""


class InputError(Exception):
    """Bad input from the user (a flag, a file, a directory, an env name): the message is one line naming the
    bad value. Not a ValueError: tyro turns a ValueError raised while it builds a config into a multi-line box."""


class InputValueError(InputError, ValueError):
    """An `InputError` that is also a `ValueError`, for library functions whose callers expect a ValueError for a
    bad argument (an unknown env name or override, a buffer that does not fit). Never raise it from a config's
    `__post_init__` (see `InputError`)."""


class InputTypeError(InputError, TypeError):
    """An `InputError` that is also a `TypeError`: an argument of the Python API of the wrong type (a dict where a
    `TrainConfig` belongs, an env name where an env object belongs), named with what was expected."""


def type_name(value) -> str:
    """`value`'s type as a message names it: "None", "a dict", "the str 'FetchPush'"."""
    if value is None:
        return "None"
    if isinstance(value, str):
        return f"the str {value!r}"
    name = type(value).__name__
    return f"{'an' if name[:1].lower() in 'aeiou' else 'a'} {name}"

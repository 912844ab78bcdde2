"""One base exception for the project, fatal ones (exit 2) the user must fix."""


class SkelfuseError(Exception):
    """Base of every error skelfuse raises on purpose."""


class FatalError(SkelfuseError):
    """Bad input that the user must fix (config, recording, arguments): the command exits 2."""


class InputError(FatalError):
    """A bad input file: the message names the file, the line (if any) and the field."""

    def __init__(self, source: str, message: str, line: int | None = None) -> None:
        where = f"{source}:{line}" if line is not None else source
        super().__init__(f"{where}: {message}")
        self.source = source
        self.line = line


class ConfigError(FatalError):
    """An invalid cell config; carries every problem found, each with its dotted key."""

    def __init__(self, source: str, problems: list[str]) -> None:
        lines = "\n".join(f"  - {p}" for p in problems)
        super().__init__(f"{source}: {len(problems)} problem(s) in the config:\n{lines}")
        self.source = source
        self.problems = problems

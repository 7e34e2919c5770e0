"""The exception tree: every error a user can cause carries the data to explain it in one line."""

from __future__ import annotations


class CompanionError(Exception):
    """Base of every error companion raises on purpose."""


class ConfigError(CompanionError):
    """A config file is invalid: carries the file, the dotted key and (where known) the line."""

    def __init__(self, file: str, key: str, message: str, line: int | None = None) -> None:
        self.file = file
        self.key = key
        self.message = message
        self.line = line
        super().__init__(self.one_line())

    def one_line(self) -> str:
        """Return ``file:line: key: message`` (line omitted when unknown)."""
        where = f"{self.file}:{self.line}" if self.line is not None else self.file
        return f"{where}: {self.key}: {self.message}" if self.key else f"{where}: {self.message}"


class ConfigErrors(CompanionError):
    """Several config errors found in one pass; each is reported on its own line."""

    def __init__(self, errors: list[ConfigError]) -> None:
        self.errors = errors
        super().__init__("\n".join(e.one_line() for e in errors))


class LinkError(CompanionError):
    """A MAVLink link failed or was given a bad connection string: carries the link."""

    def __init__(self, link: str, message: str) -> None:
        self.link = link
        self.message = message
        super().__init__(f"link {link}: {message}")


class ServiceError(CompanionError):
    """A local endpoint of the service (control socket, HTTP listener) cannot be opened."""

"""The one error of the scan-log package: what was wrong, and where."""

from __future__ import annotations

from robot_agent.errors import AgentError

__all__ = ["ScanLogError"]


class ScanLogError(AgentError, ValueError):
    """A log that cannot be read or written. ``str()`` names the file and the line (text
    formats) or the record index and byte offset (the fleetmap format)."""

    def __init__(
        self,
        message: str,
        *,
        path: str | None = None,
        line: int | None = None,
        offset: int | None = None,
        record: int | None = None,
    ) -> None:
        self.path = path
        self.line = line
        self.offset = offset
        self.record = record
        where = path or ""
        if line is not None:
            where += f":{line}"
        details = []
        if record is not None:
            details.append(f"record {record}")
        if offset is not None:
            details.append(f"byte {offset}")
        if details:
            where += f" ({', '.join(details)})"
        super().__init__(f"{where}: {message}" if where else message)

"""Scan logs: the fleetmap recording format (writer with rotation, reader) and readers for
CARMEN and BreezySLAM logs, with format detection. Every reader yields
:class:`ScanRecord` objects; bad input raises :class:`ScanLogError` naming the file and the
line (text logs) or the record and byte offset (fleetmap logs)."""

from robot_agent.scanlog.errors import ScanLogError
from robot_agent.scanlog.fleetmap_log import ScanLogWriter, read_fleetmap_log
from robot_agent.scanlog.formats import FORMATS, LogInfo, detect_format, open_log
from robot_agent.scanlog.record import ScanRecord

__all__ = [
    "FORMATS",
    "LogInfo",
    "ScanLogError",
    "ScanLogWriter",
    "ScanRecord",
    "detect_format",
    "open_log",
    "read_fleetmap_log",
]

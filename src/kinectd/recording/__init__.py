"""Session recordings: every wire message of a session in one MCAP file, and back.

The only module that imports ``mcap``; the layout is described in
:mod:`kinectd.recording.mcap_file`.
"""

from kinectd.recording.mcap_file import (
    DEFAULT_CHUNK_SIZE_BYTES,
    MESSAGE_ENCODING,
    METADATA_NAME,
    PROFILE,
    CheckedChunks,
    Compression,
    ReadStats,
    RecordedMessage,
    RecordingError,
    RecordingSummary,
    RecordingWriteError,
    RecordingWriter,
    TopicSummary,
    read_metadata,
    read_recording,
    summarize,
)

__all__ = [
    "DEFAULT_CHUNK_SIZE_BYTES",
    "MESSAGE_ENCODING",
    "METADATA_NAME",
    "PROFILE",
    "CheckedChunks",
    "Compression",
    "ReadStats",
    "RecordedMessage",
    "RecordingError",
    "RecordingSummary",
    "RecordingWriteError",
    "RecordingWriter",
    "TopicSummary",
    "read_metadata",
    "read_recording",
    "summarize",
]

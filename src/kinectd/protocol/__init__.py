"""The messages kinectd's processes exchange, and their byte encoding (wire protocol v1).

Pure: bytes in, dataclasses out. Sockets live in kinectd.transport, files in kinectd.recording.
"""

"""Offline jobs on recordings: simulate one, fuse one, evaluate and tune the fusion.

The I/O shell around the pure core: these modules read and write recordings
(kinectd.recording) and run the same fusion code as the live service.
"""

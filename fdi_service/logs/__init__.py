"""Log readers per format that yield message-like objects the ingest understands.

The .tlog and DataFlash readers live in :mod:`fdi_service.ingest.tlog` and pymavlink; PX4 ULog
is read here (:mod:`.ulog`, through pyulog).
"""

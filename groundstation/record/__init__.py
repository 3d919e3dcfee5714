"""Recording: the in-memory trace, the MCAP flight log (writer and reader), its protobuf messages
and the viewer topics (Foxglove, Rerun) written beside them.

Imports groundstation.core and groundstation.config; the only package that imports mcap.
No driver.
"""

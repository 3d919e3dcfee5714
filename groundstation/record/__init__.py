"""Recording: what a run leaves behind. The in-memory trace (`TraceArrays`, read by metrics and
figures), the MCAP flight log (writer, and the reader behind `gs replay`) with its protobuf
messages, and the viewer topics (Foxglove, Rerun) written beside the ticks. The tick's fields are
listed once, in `schema`, and generate the log message, its encoder and decoder, and TraceArrays.

May import groundstation.core and groundstation.config (and numpy, yaml); the only package that
imports mcap, protobuf and the Foxglove schemas. No driver, no mission, no app.
"""

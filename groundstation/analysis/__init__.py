"""After a run: metrics (summary.json), figures, and `gs replay` of a log.

Imports groundstation.core, groundstation.config and groundstation.record; no driver, no app.
"""

"""Watching the twin: offscreen videos (twin.viz.video) and rerun recordings (twin.viz.rerun_log)."""

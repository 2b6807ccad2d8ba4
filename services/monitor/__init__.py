"""Monitor: a read-only bus client that shows a cell in rerun (live viewer and/or .rrd file)."""

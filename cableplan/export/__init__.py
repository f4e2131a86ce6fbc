"""Writers of the plan directory's files (docs/cli.md: dense CSV, Crazyswarm poly, NPZ, summary)."""

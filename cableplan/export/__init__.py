"""Writers of the files of SPEC section 3 (dense CSV, Crazyswarm poly, NPZ, summary)."""

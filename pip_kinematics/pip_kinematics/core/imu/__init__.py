"""IMU input: the synchroniser, the calibration (solvers and file store), the per-frame ingest."""

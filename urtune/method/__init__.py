"""The method: pure numerics (numpy/scipy) — identification, the survey fit, the KC design,
the PID, margins, predictions and the verdict. Nothing here is async or imports the engine."""

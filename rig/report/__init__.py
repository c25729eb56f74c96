"""Reports people look at: run figures, the suite report (HTML), JUnit, compare, replay."""

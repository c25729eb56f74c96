"""HIL rig: harness, scenarios, scoring, reports, CLI."""

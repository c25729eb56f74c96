"""`rig sweep`: grids and Monte Carlo sweeps of closed-loop cases in the one-process sim tier."""

"""Inputs: scenario files, controller configs, reference profiles. Parsed once, passed down as objects."""

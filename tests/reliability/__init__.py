"""Reliability suite (issue #12): bad input, faults, numerics, fuzzing, determinism, security, memory."""

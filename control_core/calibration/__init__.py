"""Calibration: the link model of section 12b identified on the user's own platform, and its
document (docs/SPEC.md section 12b, docs/API.md "Calibrations")."""

"""The seed paper's printed design numbers (seeds/000 Tables 1-3), for comparison.

Kept verbatim, errors included (DESIGN.md s4): Table 2 is not the reciprocal of
Table 1 (up to 2.6 % off; its row 10 is copied from Table 1), and Table 3's "dS"
columns hold ``dL = Z_c dl / f``.
"""

__all__ = ["TABLE_1", "TABLE_2", "TABLE_3"]

# Target: (radius m, alpha deg, dS mm for dL = 0.05 mm).
TABLE_1 = {
    "T1": (8.650, 16.654, 0.12386),
    "T2": (13.650, 43.977, 0.06905),
    "T3": (18.250, 59.536, 0.05801),
    "T4": (23.150, 69.778, 0.05227),
    "T5": (28.250, 76.755, 0.04852),
    "T6": (33.650, 81.937, 0.04989),
    "T7": (39.100, 85.839, 0.05001),
    "T8": (44.250, 88.762, 0.05001),
    "T9": (48.700, 90.876, 0.04994),
    "T10": (53.000, 92.651, 0.04982),
}
# Target: dL mm needed for dS = 0.05 mm.
TABLE_2 = {
    "T1": 0.0204,
    "T2": 0.0365,
    "T3": 0.0434,
    "T4": 0.0483,
    "T5": 0.0502,
    "T6": 0.0501,
    "T7": 0.0501,
    "T8": 0.0501,
    "T9": 0.0503,
    "T10": 0.04982,
}
# Camera: (radius range m, focal length mm, pixel um, "dS" farthest mm, "dS" nearest mm,
# minimum focal length mm from the text of s5.3).
TABLE_3 = {
    "C1": ((6.0, 30.0), 60.0, 3.2, 0.0377, 0.0106, 44.2),
    "C2": ((30.0, 55.0), 120.0, 3.2, 0.0427, 0.0294, 100.3),
}

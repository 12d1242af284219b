"""Numeric limits every layer checks its inputs against (no dependency: any layer may import it)."""

#: Largest ``|x|`` or ``|y|``, metres, of the points the metrics score, in their frame (the
#: agent frame of ontrack's samples, i.e. relative to the sample's origin; prediction files are
#: checked against their sample's origin). 100 km is more than 100 times the farthest a road
#: vehicle gets in any benchmark's horizon (8 s at 100 m/s = 800 m) and beyond any sample's
#: map crop, yet small enough that float64 geometry is exact to ~1e-11 m and float32 to ~1 cm
#: there, and squared distances (1e10 m^2) are nowhere near overflow. Beyond it the crossing
#: tests lose their precision (at 1e17 m a float64 step is 16 m: a point far off the road came
#: out inside) and squares overflow (1e155 gave 0 everywhere): such values are errors.
COORDINATE_RANGE = 1e5

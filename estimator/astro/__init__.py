"""Constants, time scales, frames and rotations, geodesy: the vocabulary every other layer uses."""

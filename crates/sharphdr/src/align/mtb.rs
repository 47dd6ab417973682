//! Median-threshold and exclusion bitmaps, pyramids, XOR cost.

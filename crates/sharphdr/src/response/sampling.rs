//! Choosing sample pixels: flat, unclipped, valid in every frame, spread over the codes.

//! The forward model of a hand-held bracket (tests, benches, `simulate`).

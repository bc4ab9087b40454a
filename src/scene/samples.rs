//! Deterministic procedural sample scenes (written to `scenes/`).

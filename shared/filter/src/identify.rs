//! AR identification (placeholder).

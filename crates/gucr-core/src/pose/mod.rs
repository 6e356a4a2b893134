//! Absolute pose estimation on bearing vectors.

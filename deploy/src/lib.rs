//! PPL-rs deployment: the estimator and actor at 50 Hz on a Go2 over Zenoh.

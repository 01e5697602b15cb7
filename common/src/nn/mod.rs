//! Network inference on faer (owned by the network-math work, issue 4).

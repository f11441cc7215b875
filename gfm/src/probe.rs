//! Layer-probe trainer (issue 9): owned by the ground-head engineer.

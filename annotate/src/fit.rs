//! Fitting the third-view camera from end-effector positions and pointed pixels (RANSAC DLT + refinement).

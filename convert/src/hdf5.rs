//! LIBERO / robomimic HDF5 demonstrations.

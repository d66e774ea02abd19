//! Building steps of one episode: state, delta-pose actions, no-op filter.

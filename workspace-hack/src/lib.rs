//! No code. This crate only unifies the features of the lean client's
//! dependencies with the full build's; its Cargo.toml says why.

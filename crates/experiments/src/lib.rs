//! Typed experiment configs and one function per experiment. The only crate that knows
//! configs and run folders; `xtask` calls into it, nothing else depends on it.

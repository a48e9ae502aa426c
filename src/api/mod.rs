//! The HTTP layer: routing, request parsing and validation, error mapping. Handlers are thin:
//! they parse, validate, call a domain module on the [`pool::ComputePool`] and map errors.

pub mod accuracy;
pub mod error;
pub mod pool;
pub mod state;

//! The paper's closed forms and their exact counterparts (issue 3). STUB.

/// Errors of the theory layer.
#[derive(Debug, thiserror::Error)]
pub enum TheoryError {
    #[error("{0}")]
    Invalid(String),
}

//! The one error type of the core. The binding maps each variant to one Python exception class.

use std::fmt;

#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// A caller passed a value the model cannot accept. `name` is the argument's name as the
    /// user wrote it; `message` says what is wrong and how to fix it.
    InvalidArgument { name: &'static str, message: String },
    /// The step would leave no hypothesis alive; the tracker is left as it was before the step.
    TrackingLost { step: usize, reason: String },
    /// The step would leave more than `max_hypotheses` leaves and the tracker was told to
    /// fail rather than cut; it is left as it was before the step.
    LimitExceeded {
        step: usize,
        leaves: usize,
        max: usize,
    },
    /// The caller's interrupt check said stop; the tracker is left at step `step - 1`.
    Interrupted { step: usize },
}

impl Error {
    pub(crate) fn invalid(name: &'static str, message: impl Into<String>) -> Self {
        Error::InvalidArgument {
            name,
            message: message.into(),
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::InvalidArgument { name, message } => write!(f, "{name}: {message}"),
            Error::TrackingLost { step, reason } => write!(
                f,
                "tracking lost at step {step}: {reason}; the tracker is left at step {}",
                step - 1
            ),
            Error::Interrupted { step } => write!(
                f,
                "interrupted during step {step}; the tracker is left at step {}",
                step - 1
            ),
            Error::LimitExceeded { step, leaves, max } => write!(
                f,
                "step {step} would leave {leaves} hypotheses, more than max_hypotheses = {max}; the tracker is left at step {}",
                step - 1
            ),
        }
    }
}

impl std::error::Error for Error {}

pub type Result<T> = std::result::Result<T, Error>;

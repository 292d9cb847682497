//! The crate's one error type. Messages name the operation and the value at fault, so that a CLI
//! user or a page visitor can act on them; the wasm boundary turns them into `JsError` in one place.

/// Everything that can go wrong in the lab's core code.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A command-line flag, URL parameter or exported-function argument that cannot be used.
    #[error("invalid {what} `{value}`: {reason}")]
    InvalidArgument {
        /// Which argument (a flag such as `--seed`, or a parameter name).
        what: String,
        /// The value as given.
        value: String,
        /// What was expected instead.
        reason: String,
    },
    /// An action that is not 7 finite numbers.
    #[error("invalid action {values:?}: {reason}")]
    InvalidAction {
        /// The action as given.
        values: Vec<f32>,
        /// What is wrong with it.
        reason: String,
    },
    /// The simulation left the physically plausible region (a NaN, or a body far off the table).
    #[error("physics diverged at tick {tick}: body `{body}` is at {position:?}; reset the scene")]
    PhysicsDiverged {
        /// Control tick at which the divergence was seen.
        tick: u64,
        /// Name of the first body found out of bounds.
        body: String,
        /// Its position, metres.
        position: [f32; 3],
    },
    /// A dataset, weight or report file that cannot be used: missing, truncated, corrupted, of
    /// another version, or not matching what refers to it.
    #[error("file `{file}`: {reason}")]
    Data {
        /// The file at fault.
        file: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A graphics set-up or drawing failure (no adapter, surface lost, ...).
    #[error("graphics: {0}")]
    Graphics(String),
}

/// `Result` with the crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// Shorthand for [`Error::InvalidArgument`].
    pub fn invalid(what: impl Into<String>, value: impl ToString, reason: impl Into<String>) -> Self {
        Self::InvalidArgument { what: what.into(), value: value.to_string(), reason: reason.into() }
    }

    /// An [`Error::InvalidArgument`] renamed `what(old name)` (a setting's field named as the CLI
    /// flag or the page's key that set it); any other error unchanged.
    pub fn renamed(self, what: impl Fn(&str) -> String) -> Self {
        match self {
            Self::InvalidArgument { what: w, value, reason } => Self::InvalidArgument { what: what(&w), value, reason },
            other => other,
        }
    }
}

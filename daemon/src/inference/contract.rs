//! The contract's version and how a model's metadata can break it: the bottom of
//! inference/, which the metadata readers (model.rs, context.rs) and the engine's error
//! type all name.

/// The newest contract version this daemon implements; it also loads versions 1 and 2.
pub const CONTRACT_VERSION: &str = "3";

/// Why a model's metadata breaks the contract.
#[derive(Debug, thiserror::Error)]
pub enum MetadataError {
    /// ONNX Runtime could not read the metadata.
    #[error("ONNX Runtime cannot read the metadata")]
    Read(#[source] ort::Error),
    /// A key of the model's contract version is absent.
    #[error("metadata `{key}` is missing")]
    Missing {
        /// The key.
        key: &'static str,
    },
    /// A value is not the JSON its key calls for.
    #[error("metadata `{key}` is not valid")]
    Json {
        /// The key.
        key: &'static str,
        /// The parser's error.
        #[source]
        source: serde_json::Error,
    },
    /// `terraspec.contract` names a version this daemon does not speak.
    #[error("metadata `terraspec.contract` is {found:?}, this daemon speaks \"1\", \"2\" and {CONTRACT_VERSION:?}")]
    Contract {
        /// The value found.
        found: String,
    },
    /// A value breaks a rule of the contract.
    #[error("metadata `{key}`: {rule}")]
    Invalid {
        /// The key.
        key: &'static str,
        /// The rule and how the value breaks it.
        rule: String,
    },
}

/// A value of `key` that breaks `rule`.
pub(crate) fn invalid(key: &'static str, rule: impl Into<String>) -> MetadataError {
    MetadataError::Invalid { key, rule: rule.into() }
}

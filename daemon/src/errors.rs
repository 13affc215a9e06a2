//! Why the daemon could not start ([`BuildError`]) or stopped badly ([`RunError`]): one
//! variant per stage, each keeping its cause as its `source`.

use terraspec_ipc::transport::OpenError;

use crate::inference::EngineError;

/// A stage of [`crate::Daemon::build`] failed.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// Loading ONNX Runtime or the model, or choosing its execution provider.
    #[error("loading the model")]
    Model(#[source] EngineError),
    /// Creating the daemon's iceoryx2 node.
    #[error("creating the iceoryx2 node")]
    Node(#[source] OpenError),
    /// Opening the camera's frame and the pose services.
    #[error("opening the camera and pose services")]
    Intake(#[source] OpenError),
    /// Opening the contact-sample service.
    #[error("opening the contact service")]
    Contacts(#[source] OpenError),
    /// Opening the remote-evidence service (`[remote]`).
    #[error("opening the remote-evidence service")]
    Remote(#[source] OpenError),
    /// Opening the map, updates, spectra, stats and corrections services.
    #[error("opening the map services")]
    Outputs(#[source] OpenError),
    /// Opening the query service.
    #[error("opening the query service")]
    Queries(#[source] OpenError),
    /// Starting a detached sink's thread.
    #[error("starting the {sink} sink's thread")]
    SinkThread {
        /// The sink.
        sink: &'static str,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
}

/// [`crate::Daemon::run`] stopped, but not cleanly.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// A sink could not take the final map at shutdown (the last snapshot is not on disk).
    #[error("stopping: {failed} message(s) to the sinks failed at shutdown (the last map may not be saved)")]
    Shutdown {
        /// Messages refused or dropped at shutdown.
        failed: u64,
    },
}

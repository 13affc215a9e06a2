//! An error printed with every source beneath it, for a log line.

use std::error::Error;
use std::fmt;

/// An error with every source after it, joined by ": ", for a log line.
#[derive(Clone, Copy)]
pub struct Chain<'a>(pub &'a (dyn Error + 'static));

impl fmt::Display for Chain<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)?;
        let mut source = self.0.source();
        while let Some(e) = source {
            write!(f, ": {e}")?;
            source = e.source();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("loading the model")]
    struct Outer(#[source] std::io::Error);

    #[test]
    fn every_source_is_printed_once_in_order() {
        let e = Outer(std::io::Error::new(std::io::ErrorKind::PermissionDenied, "denied"));
        assert_eq!(Chain(&e).to_string(), "loading the model: denied");
    }
}

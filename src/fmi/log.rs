//! The log of one instance: the master's debug-logging settings (which categories, on or off)
//! over a [`Sink`] that hands a line to the master's callback. A line's status says how important
//! it is; it never changes the status of the call that logs it (docs/status-policy.md).
//!
//! FMI 2.0 and 3.0 differ only in the callback (FMI 2.0's takes the instance name and a printf
//! format, FMI 3.0's the plain text), so each version's sink is a few lines in `crate::abi`, and
//! the filtering here is written once.

use super::model::{category, Logger, ModelError, Status};
use super::table::ModelDescription;

/// Where a log line goes: the master's callback.
pub trait Sink: Send {
    fn emit(&self, status: Status, category: &str, message: &str);
}

/// The log of one instance.
pub struct Log {
    /// None when the master gave no callback: nothing is ever emitted.
    sink: Option<Box<dyn Sink>>,
    logging_on: bool,
    /// The model's categories, and which of them fmiXSetDebugLogging enabled.
    categories: Vec<&'static str>,
    enabled: Vec<bool>,
}

impl Log {
    /// `desc` is None before the model is known (a refused instantiation): then every category
    /// passes.
    pub fn new(
        sink: Option<Box<dyn Sink>>,
        logging_on: bool,
        desc: Option<&ModelDescription>,
    ) -> Self {
        let categories: Vec<&'static str> = desc
            .map(|d| d.log_categories.iter().map(|c| c.name).collect())
            .unwrap_or_default();
        Log {
            sink,
            logging_on,
            enabled: vec![true; categories.len()],
            categories,
        }
    }

    fn category_index(&self, category: &str) -> Option<usize> {
        self.categories.iter().position(|c| *c == category)
    }

    /// Logs under the standard category of `status`.
    pub fn status(&self, status: Status, message: &str) {
        self.log(status, category::of_status(status), message);
    }

    /// fmiXSetDebugLogging: no categories means all of them.
    pub fn set_debug_logging(&mut self, on: bool, categories: &[&str]) -> Result<(), ModelError> {
        let mut enabled = vec![categories.is_empty(); self.categories.len()];
        for c in categories {
            match self.category_index(c) {
                Some(i) => enabled[i] = true,
                None => {
                    return Err(ModelError::error(
                        category::ERROR,
                        format!(
                            "log category `{c}` is not declared; declared: {}",
                            self.categories.join(", ")
                        ),
                    ));
                }
            }
        }
        self.logging_on = on;
        self.enabled = enabled;
        Ok(())
    }
}

impl Logger for Log {
    fn enabled(&self, category: &str) -> bool {
        self.sink.is_some()
            && self.logging_on
            && self
                .category_index(category)
                .is_none_or(|i| self.enabled[i])
    }

    /// Warnings and worse always reach the master (a master that turned debug logging off still
    /// needs to know why a call failed); other messages only when their category is enabled.
    fn log(&self, status: Status, category: &str, message: &str) {
        if status >= Status::Warning || self.enabled(category) {
            if let Some(sink) = &self.sink {
                sink.emit(status, category, message);
            }
        }
    }
}

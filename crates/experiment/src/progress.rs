//! How long work reports to its caller and how the caller asks it to stop.

use std::sync::atomic::{AtomicBool, Ordering};

/// Where the pipeline reports what it does: a line per finished stage, and a [`Task`] for
/// each long piece of work (an extraction, a training, the trainings together). Called
/// from the threads that run the trainings, hence `Sync`.
pub trait Progress: Sync {
    /// A line for the user: a stage done, a cache hit, a resumed training.
    fn message(&self, line: &str);

    /// A piece of work begins: `len` steps (epochs, trainings), or `None` when the count
    /// is not known in advance (an extraction's iterations). It ends when the task drops.
    fn task(&self, name: &str, len: Option<u64>) -> Box<dyn Task + '_>;
}

/// One piece of work in progress (the trainings together are advanced from several threads).
pub trait Task: Sync {
    /// `position` steps done; `message` says how it goes (a loss, an R2).
    fn set(&self, position: u64, message: &str);
}

/// Reports nothing: for tests and programs that want only the result.
#[derive(Clone, Copy, Debug, Default)]
pub struct Quiet;

impl Progress for Quiet {
    fn message(&self, _line: &str) {}

    fn task(&self, _name: &str, _len: Option<u64>) -> Box<dyn Task + '_> {
        Box::new(Quiet)
    }
}

impl Task for Quiet {
    fn set(&self, _position: u64, _message: &str) {}
}

/// Asks long work to stop at its next safe point: a training ends its epoch, saves its
/// checkpoint and returns, and the pipeline returns [`crate::Error::Stopped`]; the same
/// call again resumes. The flag belongs to the caller (a signal handler may set it).
#[derive(Clone, Copy, Debug)]
pub struct Cancel<'a>(&'a AtomicBool);

impl<'a> Cancel<'a> {
    pub fn new(flag: &'a AtomicBool) -> Self {
        Cancel(flag)
    }

    /// A token nobody cancels.
    pub fn never() -> Cancel<'static> {
        static NEVER: AtomicBool = AtomicBool::new(false);
        Cancel(&NEVER)
    }

    pub fn is_cancelled(self) -> bool {
        self.0.load(Ordering::SeqCst)
    }

    /// The flag itself, for the library crates that poll one.
    pub fn flag(self) -> &'a AtomicBool {
        self.0
    }
}

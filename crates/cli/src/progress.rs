//! The pipeline's progress as the terminal shows it: a bar per task under each other,
//! messages above them (plain lines where stdout is not a terminal).

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use tvsyn_experiment::{Progress, Task};

#[derive(Default)]
pub struct Bars(MultiProgress);

impl Bars {
    pub fn new() -> Self {
        Bars(MultiProgress::new())
    }
}

impl Progress for Bars {
    fn message(&self, line: &str) {
        if self.0.is_hidden() {
            println!("{line}");
        } else {
            self.0.println(line).unwrap_or(());
        }
    }

    fn task(&self, name: &str, len: Option<u64>) -> Box<dyn Task + '_> {
        let bar = match len {
            Some(len) => self.0.add(ProgressBar::new(len)).with_style(
                ProgressStyle::with_template("{prefix:>22} {bar:30} {pos}/{len} {msg} [{elapsed}<{eta}]")
                    .expect("valid template"),
            ),
            None => self.0.add(ProgressBar::new_spinner()).with_style(
                ProgressStyle::with_template("{spinner} {prefix} [{elapsed}] {msg}").expect("valid template"),
            ),
        };
        bar.set_prefix(name.to_string());
        Box::new(BarTask { bar, bars: &self.0 })
    }
}

struct BarTask<'a> {
    bar: ProgressBar,
    bars: &'a MultiProgress,
}

impl Task for BarTask<'_> {
    fn set(&self, position: u64, message: &str) {
        self.bar.set_position(position);
        if !message.is_empty() {
            self.bar.set_message(message.to_string());
        }
    }
}

impl Drop for BarTask<'_> {
    fn drop(&mut self) {
        self.bar.finish_and_clear();
        self.bars.remove(&self.bar);
    }
}

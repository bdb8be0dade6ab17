//! Benchmark titles that criterion keeps whole. Criterion cuts a title
//! (group/function) at 100 characters and numbers the titles it has made
//! equal ("... #2"), so benchmarks of one group would read alike in its
//! output and in `scripts/gpu-bench.sh`'s results file. A group names the
//! adapter (cut to [`ADAPTER_CHARS`]) and, where it matters, one short
//! detail; [`Group::title`] checks each title as it would be with the
//! longest adapter name and detail, so a title that fits here fits on
//! every machine.

use pairloc::gpu::Gpu;

/// Criterion's longest title kept whole (`criterion::report`).
pub const TITLE_CHARS: usize = 100;
/// The adapter's name as a group shows it: llvmpipe's is 32 characters,
/// "NVIDIA H100 80GB HBM3" 21.
pub const ADAPTER_CHARS: usize = 40;

/// A group's name, and how much shorter it is than with the longest
/// adapter name and detail.
pub struct Group {
    pub name: String,
    slack: usize,
}

impl Group {
    /// `{what} [{adapter}]`.
    pub fn new(what: &str, gpu: &Gpu) -> Group {
        let adapter = adapter(gpu);
        Group { name: format!("{what} [{adapter}]"), slack: ADAPTER_CHARS - adapter.chars().count() }
    }

    /// `{what} [{adapter}{separator}{detail}]`, the detail one of several
    /// of which the longest has `longest_detail` characters.
    pub fn with_detail(what: &str, gpu: &Gpu, separator: &str, detail: &str, longest_detail: usize) -> Group {
        let adapter = adapter(gpu);
        let slack = ADAPTER_CHARS - adapter.chars().count() + longest_detail.saturating_sub(detail.chars().count());
        Group { name: format!("{what} [{adapter}{separator}{detail}]"), slack }
    }

    /// `function`, once its title is checked to fit criterion's.
    pub fn title(&self, function: String) -> String {
        let longest = self.name.chars().count() + 1 + function.chars().count() + self.slack;
        assert!(longest <= TITLE_CHARS, "benchmark title {}/{function} takes {longest} characters with the longest adapter name: criterion cuts it at {TITLE_CHARS}", self.name);
        function
    }
}

/// The characters of the longest of `details` ([`Group::with_detail`]).
pub fn longest<const N: usize>(details: [&str; N]) -> usize {
    details.iter().map(|d| d.chars().count()).max().unwrap_or(0)
}

/// `gpu`'s adapter name, cut to [`ADAPTER_CHARS`].
fn adapter(gpu: &Gpu) -> String {
    let name = &gpu.info.name;
    if name.chars().count() <= ADAPTER_CHARS {
        return name.clone();
    }
    format!("{}~", name.chars().take(ADAPTER_CHARS - 1).collect::<String>())
}

//! How long-running work (`eval`'s loops) reports how far it got, for the command line's
//! progress bar. The library reports; it draws nothing.

/// Told the amount of work and each piece done, from any thread.
pub trait Progress: Sync {
    /// The pieces of work in all (frames, photos), when known.
    fn set_total(&self, total: u64);
    /// `n` more pieces are done.
    fn advance(&self, n: u64);
}

/// No report.
impl Progress for () {
    fn set_total(&self, _: u64) {}
    fn advance(&self, _: u64) {}
}

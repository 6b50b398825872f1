//! The end-of-run report of one stage, returned by every transport.

use serde::Serialize;

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StageReport {
    pub name: String,
    pub kind: String,
    pub pid: u32,
    pub msgs_in: u64,
    pub msgs_out: u64,
    /// Messages missing in the input sequence numbers.
    pub gaps: u64,
    /// Sends that reached fewer consumers than the pipeline has.
    pub undelivered: u64,
    /// Messages the upstream publishers sent that this stage neither received
    /// nor counted as a gap (e.g. END_OF_STREAM lost with a crashed process):
    /// sum over inputs of published - received - gaps, from the final health.
    pub missed: u64,
    pub rejected: u64,
    /// Input messages refused by the channel checks (foreign publisher,
    /// wrong layout or kind, time not finite or going back): never applied.
    pub refused: u64,
    /// Output messages the rate throttle dropped.
    pub throttled: u64,
    /// The data time the stage reached (latest `t_s` it applied or
    /// published), s; null before its first message.
    pub t_data_s: f64,
    pub restarts: u32,
    /// Restarts after which the stage rebuilt its state exactly (its input
    /// journal, or a source's position): its outputs equal an unfaulted run's.
    pub resumed: u64,
    /// Restarts after which it could not: its outputs after that restart
    /// are not an unfaulted run's (the run ends `finished_with_gaps`).
    pub state_lost: u64,
    pub wall_s: f64,
    /// "finished", "stopped", "failed: ..."
    pub ending: String,
}

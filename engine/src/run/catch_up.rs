//! The one catch-up policy, for every front door, in real time only (a file read as fast as
//! possible or an offline render never adapts and never skips):
//!
//! 1. Frames late: once 30 frames have been committed since the last look, if the median
//!    latency (audio arrived → frame committed) exceeds the buffering, one hop and 0.25 s, the
//!    model is made cheaper ([`WindowModel::reduce_cost`], e.g. fewer diffusion steps) and, when
//!    it cannot be, the hop doubles up to `max_hop` (with `adapt` on).
//! 2. Input piling up: when the audio waiting exceeds `max_backlog_s`, the model is made
//!    cheaper and the waiting audio is skipped (frames would arrive long after their sound);
//!    the timeline moves on by what was skipped.

use crate::plan::WindowPlan;
use crate::scheduler::{Scheduler, WindowModel};
use crate::source::Source;
use crate::Result;

use super::{Adaptation, StreamOptions};

use facecast_protocol::clock::FPS;

/// Frames committed between two looks at the latency.
const LAG_WINDOW: usize = 30;
/// Slack over the buffering and one hop before frames count as late, seconds.
const LATE_SLACK_S: f64 = 0.25;

/// The policy's settings and what it has seen since its last look.
#[derive(Debug, Clone)]
pub struct CatchUp {
    /// Reduce cost and lengthen hops when frames are late.
    pub adapt: bool,
    /// Longest hop, frames.
    pub max_hop: usize,
    /// Most input waiting before it is skipped, seconds.
    pub max_backlog_s: f64,
    /// Model-rate samples skipped so far.
    pub skipped: u64,
    lags: Vec<f64>,
}

impl CatchUp {
    /// The policy of `opts`.
    pub fn new(opts: &StreamOptions) -> Self {
        Self {
            adapt: opts.adapt,
            max_hop: opts.max_hop,
            max_backlog_s: opts.max_backlog_s,
            skipped: 0,
            lags: Vec::new(),
        }
    }

    /// Rule 1, after frames were committed with latencies `lags` (seconds).
    pub fn after_audio<M: WindowModel>(
        &mut self,
        lags: &[f64],
        scheduler: &mut Scheduler<M>,
        at_frame: u64,
    ) -> Result<Option<Adaptation>> {
        self.lags.extend_from_slice(lags);
        if !self.adapt || self.lags.len() < LAG_WINDOW {
            return Ok(None);
        }
        let mut w = std::mem::take(&mut self.lags);
        w.sort_by(f64::total_cmp);
        let plan = scheduler.plan();
        let budget = plan.buffering_s() + plan.hop as f64 / FPS as f64 + LATE_SLACK_S;
        if w[w.len() / 2] <= budget {
            return Ok(None);
        }
        if let Some(action) = scheduler.model_mut().reduce_cost() {
            return Ok(Some(Adaptation { at_frame, action }));
        }
        if plan.hop * 2 <= self.max_hop {
            let m = scheduler.model_mut().frame_multiple();
            let next = WindowPlan::new(plan.context, plan.hop * 2, plan.lookahead, m)?;
            scheduler.set_plan(next)?;
            return Ok(Some(Adaptation {
                at_frame,
                action: format!("hop {} → {} frames", plan.hop, next.hop),
            }));
        }
        Ok(None)
    }

    /// Rule 2, before the next event: `behind` seconds of input are waiting.
    pub fn on_backlog<M: WindowModel>(
        &mut self,
        behind: f64,
        source: &mut dyn Source,
        scheduler: Option<&mut Scheduler<M>>,
        at_frame: u64,
    ) -> Option<Adaptation> {
        if behind < self.max_backlog_s {
            return None;
        }
        let cheaper = scheduler.and_then(|s| s.model_mut().reduce_cost());
        let skipped = source.skip_backlog();
        self.skipped += skipped;
        let mut action = format!("{behind:.1} s behind: skipped the audio waiting");
        if let Some(what) = cheaper {
            action = format!("{action}; {what}");
        }
        Some(Adaptation { at_frame, action })
    }
}

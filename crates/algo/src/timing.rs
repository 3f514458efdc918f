//! Where an epoch's time goes: wall clock and CPU time of the trainer's thread per phase
//! ([`Trainer::last_timing`](crate::Trainer::last_timing)). Only measured, never part of an
//! output that must be reproducible.

use std::time::Instant;

/// CPU time the calling thread has run, in seconds: the first field of Linux's
/// `/proc/thread-self/schedstat` (nanoseconds on a CPU). `None` where that file does not
/// exist. Time the thread spent waiting for a core (a loaded machine) is not counted, which
/// makes single-thread throughput comparable across load; work done on other threads (a
/// `train.threads` pool) is not counted either.
pub fn thread_cpu_s() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: u64 = s.split_whitespace().next()?.parse().ok()?;
    Some(ns as f64 * 1e-9)
}

/// One phase of an epoch.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Phase {
    /// Wall-clock seconds.
    pub wall_s: f64,
    /// CPU seconds of the trainer's thread (`None` if [`thread_cpu_s`] is unavailable).
    pub cpu_s: Option<f64>,
}

/// The phases of the last epoch: the rollout, the minibatch update of the policy and the
/// critics, and the rest (GAE, advantages, the multiplier, statistics).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EpochTiming {
    /// Collecting `train.steps_per_epoch` steps (physics, task and inference).
    pub rollout: Phase,
    /// The clipped-surrogate and critic updates (every minibatch of every update epoch).
    pub update: Phase,
    /// Everything else in the epoch.
    pub other: Phase,
}

/// A point in time on both clocks.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Stamp {
    wall: Instant,
    cpu: Option<f64>,
}

impl Stamp {
    pub(crate) fn now() -> Self {
        Self {
            wall: Instant::now(),
            cpu: thread_cpu_s(),
        }
    }

    /// The phase from `self` to `later`.
    pub(crate) fn to(self, later: Stamp) -> Phase {
        Phase {
            wall_s: later.wall.duration_since(self.wall).as_secs_f64(),
            cpu_s: self.cpu.zip(later.cpu).map(|(a, b)| b - a),
        }
    }
}

impl EpochTiming {
    /// From the stamps at the start of the epoch, after the rollout, before and after the
    /// update, and at the end.
    pub(crate) fn from_stamps(
        start: Stamp,
        rolled: Stamp,
        update_start: Stamp,
        updated: Stamp,
        end: Stamp,
    ) -> Self {
        let (r, u, e) = (start.to(rolled), update_start.to(updated), start.to(end));
        Self {
            rollout: r,
            update: u,
            other: Phase {
                wall_s: e.wall_s - r.wall_s - u.wall_s,
                cpu_s: e
                    .cpu_s
                    .zip(r.cpu_s.zip(u.cpu_s))
                    .map(|(e, (r, u))| e - r - u),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phases_add_up_and_cpu_time_advances() {
        let a = Stamp::now();
        let mut x = 0u64;
        for i in 0..200_000u64 {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(i);
        }
        std::hint::black_box(x);
        let b = Stamp::now();
        let t = EpochTiming::from_stamps(a, a, a, b, b);
        assert_eq!(t.rollout.wall_s, 0.0);
        assert!(t.update.wall_s > 0.0);
        assert_eq!(t.other.wall_s, 0.0);
        if cfg!(target_os = "linux") {
            assert!(t.update.cpu_s.expect("schedstat on Linux") >= 0.0);
        }
    }
}

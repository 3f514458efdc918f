//! A crew of threads for the update's thousands of small parallel steps.
//!
//! A PPO update of the flagship is ≈ 640 minibatches of 64 rows, each one parallel step of
//! ≈ 0.1 ms (the last minibatch's optimiser steps, then the chunk gradients). rayon's
//! fork-join puts an idle worker to sleep after a few dozen rounds of looking for work, and
//! on this scale the sleeper often wakes too late to take its half (measured: the second
//! thread ran a few per cent of the matrix kernels). A crew instead keeps its helpers
//! spinning on a generation counter for the whole update, so a new step starts on every
//! thread within a microsecond.
//!
//! Determinism: a step is a list of task indices and a task computes into its own buffers,
//! so which thread ran which task never reaches a number. Tasks are claimed one at a time
//! under a mutex, with the step's generation: a helper that finished the last step late
//! cannot claim a task of the next one with the last one's job.
//!
//! Affinity: each task names the thread it would rather run on (`prefer`), and a thread
//! claims its own tasks first, in index order, then anyone's. So the data a task works on
//! (a network's weights, gradients and optimiser moments) tends to stay in one core's
//! cache from step to step, while a thread that runs short still takes the others' work.
//!
//! Safe Rust only: helpers are scoped threads that live as long as [`Crew::scope`]'s body,
//! and everything a task touches is reached through `&` (locks and atomics).

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Mutex;

/// Spins (with the CPU's spin hint) before a waiting thread starts yielding its core, so
/// that a short serial stretch of the caller (a KL check, the statistics of a minibatch)
/// costs no wake-up, while a long one (or an oversubscribed machine) lets others run.
const SPINS_BEFORE_YIELD: u32 = 1 << 14;

/// The step being handed out.
#[derive(Debug)]
struct Claim<J> {
    generation: u64,
    job: Option<J>,
    /// Per task of the step: claimed already (a buffer kept across steps).
    claimed: Vec<bool>,
    /// Tasks claimed so far.
    count: usize,
    tasks: usize,
    /// Per thread, the first task index that may still be its own and unclaimed.
    own_from: Vec<usize>,
    /// The first task index that may still be unclaimed.
    any_from: usize,
}

/// The shared state of a crew; see the [module docs](self).
#[derive(Debug)]
pub(crate) struct Crew<J> {
    claim: Mutex<Claim<J>>,
    /// Threads of the crew: the caller and its helpers.
    threads: usize,
    /// The generation of the step being handed out, read by spinning helpers.
    generation: AtomicU64,
    /// Tasks of the current step finished.
    done: AtomicUsize,
    stop: AtomicBool,
    /// A helper panicked (its panic is re-raised when the scope joins it).
    failed: AtomicBool,
}

/// What the body of [`Crew::scope`] gets: runs steps on the crew.
pub(crate) struct CrewRun<'c, J, F: ?Sized, P: ?Sized> {
    crew: &'c Crew<J>,
    task: &'c F,
    prefer: &'c P,
}

/// Marks the crew failed if a helper unwinds.
struct FailOnUnwind<'c>(&'c AtomicBool);

impl Drop for FailOnUnwind<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.store(true, Ordering::Release);
        }
    }
}

/// Stops the helpers when the body ends, also by unwinding.
struct StopOnDrop<'c>(&'c AtomicBool);

impl Drop for StopOnDrop<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Release);
    }
}

/// Spins, then yields, until `ready()`.
pub(crate) fn wait_until(mut ready: impl FnMut() -> bool) {
    let mut spins = 0u32;
    while !ready() {
        if spins < SPINS_BEFORE_YIELD {
            std::hint::spin_loop();
            spins += 1;
        } else {
            std::thread::yield_now();
        }
    }
}

impl<J: Copy + Send> Crew<J> {
    /// Runs `body` with `helpers` extra threads that run `task(job, i)` for the tasks of the
    /// steps the body starts ([`CrewRun::run`]), each thread its own tasks first (task `i`
    /// is thread `prefer(job, i) % (helpers + 1)`'s; the caller is thread 0); with 0 helpers
    /// every task runs on the caller's thread, in index order.
    pub(crate) fn scope<F, P, R>(
        helpers: usize,
        task: &F,
        prefer: &P,
        body: impl FnOnce(&CrewRun<'_, J, F, P>) -> R,
    ) -> R
    where
        F: Fn(J, usize) + Sync + ?Sized,
        P: Fn(J, usize) -> usize + Sync + ?Sized,
    {
        let crew = Crew {
            claim: Mutex::new(Claim {
                generation: 0,
                job: None,
                claimed: Vec::new(),
                count: 0,
                tasks: 0,
                own_from: vec![0; helpers + 1],
                any_from: 0,
            }),
            threads: helpers + 1,
            generation: AtomicU64::new(0),
            done: AtomicUsize::new(0),
            stop: AtomicBool::new(false),
            failed: AtomicBool::new(false),
        };
        std::thread::scope(|s| {
            for h in 0..helpers {
                let crew = &crew;
                std::thread::Builder::new()
                    .name(format!("cppo-update-{h}"))
                    .spawn_scoped(s, move || crew.help(task, prefer, h + 1))
                    .expect("starting an update thread");
            }
            let _stop = StopOnDrop(&crew.stop);
            body(&CrewRun {
                crew: &crew,
                task,
                prefer,
            })
        })
    }

    /// Helper `me`'s loop: wait for a new generation, work on it, until stopped.
    fn help<F, P>(&self, task: &F, prefer: &P, me: usize)
    where
        F: Fn(J, usize) + ?Sized,
        P: Fn(J, usize) -> usize + ?Sized,
    {
        let _fail = FailOnUnwind(&self.failed);
        let mut seen = 0;
        loop {
            wait_until(|| {
                self.stop.load(Ordering::Acquire) || self.generation.load(Ordering::Acquire) != seen
            });
            if self.stop.load(Ordering::Acquire) {
                return;
            }
            seen = self.generation.load(Ordering::Acquire);
            self.work(task, prefer, me, seen);
        }
    }

    /// Thread `me` claims and runs tasks of step `generation` until none is left: its own
    /// first, in index order, then the first unclaimed.
    fn work<F, P>(&self, task: &F, prefer: &P, me: usize, generation: u64)
    where
        F: Fn(J, usize) + ?Sized,
        P: Fn(J, usize) -> usize + ?Sized,
    {
        loop {
            let (job, i) = {
                let mut guard = self.claim.lock().expect("crew claim lock");
                let c = &mut *guard;
                if c.generation != generation || c.count >= c.tasks {
                    return;
                }
                let Some(job) = c.job else { return };
                let threads = self.threads;
                let own = (c.own_from[me]..c.tasks)
                    .find(|&i| !c.claimed[i] && prefer(job, i) % threads == me);
                let i = match own {
                    Some(i) => {
                        c.own_from[me] = i + 1;
                        i
                    }
                    None => {
                        c.own_from[me] = c.tasks;
                        (c.any_from..c.tasks)
                            .find(|&i| !c.claimed[i])
                            .expect("count < tasks leaves a task unclaimed")
                    }
                };
                c.claimed[i] = true;
                c.count += 1;
                while c.any_from < c.tasks && c.claimed[c.any_from] {
                    c.any_from += 1;
                }
                (job, i)
            };
            task(job, i);
            self.done.fetch_add(1, Ordering::AcqRel);
        }
    }
}

impl<J, F, P> CrewRun<'_, J, F, P>
where
    J: Copy + Send,
    F: Fn(J, usize) + Sync + ?Sized,
    P: Fn(J, usize) -> usize + Sync + ?Sized,
{
    /// Runs tasks `0..tasks` of `job` on the crew and the caller; returns when all are done.
    ///
    /// # Panics
    /// If a helper panicked.
    pub(crate) fn run(&self, job: J, tasks: usize) {
        let crew = self.crew;
        let generation = {
            let mut c = crew.claim.lock().expect("crew claim lock");
            c.generation += 1;
            c.job = Some(job);
            // Grows to the largest step once; no allocation after that.
            c.claimed.clear();
            c.claimed.resize(tasks, false);
            c.count = 0;
            c.tasks = tasks;
            c.own_from.iter_mut().for_each(|f| *f = 0);
            c.any_from = 0;
            // Reset before publishing: only tasks of this generation count from here on.
            crew.done.store(0, Ordering::Release);
            crew.generation.store(c.generation, Ordering::Release);
            c.generation
        };
        crew.work(self.task, self.prefer, 0, generation);
        wait_until(|| {
            assert!(
                !crew.failed.load(Ordering::Acquire),
                "an update thread panicked"
            );
            crew.done.load(Ordering::Acquire) >= tasks
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_task_of_every_step_runs_exactly_once_whatever_the_helpers() {
        for helpers in [0, 1, 3] {
            let hits: Vec<AtomicUsize> = (0..64).map(|_| AtomicUsize::new(0)).collect();
            let task = |job: usize, i: usize| {
                hits[i].fetch_add(job, Ordering::Relaxed);
            };
            let prefer = |job: usize, i: usize| i / 3 + job;
            Crew::scope(helpers, &task, &prefer, |crew| {
                for step in 1..=200 {
                    crew.run(step, 1 + step % 64);
                }
            });
            // Task i ran in every step with at least i + 1 tasks, adding the step's number.
            for (i, h) in hits.iter().enumerate() {
                let want: usize = (1..=200usize).filter(|s| 1 + s % 64 > i).sum();
                assert_eq!(
                    h.load(Ordering::Relaxed),
                    want,
                    "task {i}, {helpers} helpers"
                );
            }
        }
    }

    #[test]
    fn a_panicking_task_reaches_the_caller() {
        let task = |_: (), i: usize| assert!(i != 5, "task five fails");
        let out = std::panic::catch_unwind(|| {
            Crew::scope(1, &task, &|_: (), i: usize| i, |crew| {
                for _ in 0..10 {
                    crew.run((), 8);
                }
            })
        });
        assert!(out.is_err());
    }
}

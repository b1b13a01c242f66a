//! The parallel pass of [`super::VecEnv::step`]: the agents and their output rows cut into
//! chunks of [`CHUNK`] agents, which the calling thread takes one at a time from the front and
//! rayon's workers from the back until none is left (a dynamic schedule, with the caller
//! working too).
//!
//! Why two ends: with one counter the chunks went to whichever thread asked next, so an agent's
//! state (about a kilobyte) moved between the two cores' caches from step to step. At 1024
//! agents that made two threads slower than one (3.9 M against 5.4 M steps/s from Python,
//! 2026-12-24; perf: the first loads of each agent's fields stalled). From two ends the caller
//! keeps the front agents and the helpers the back ones in every step but the most uneven.
//!
//! Why not `par_chunks_mut().for_each()`: called from outside rayon's pool (the trainer's main
//! thread, or Python's thread in `uav_policy`), that hands the whole pass to the pool's workers
//! and puts the caller to sleep until they are done, two thread wake-ups per step, and the
//! workers then spin (`sched_yield`) beside the caller's own work between steps. At 256 agents
//! (about 0.2 ms of work) `perf` of `uav_policy`'s vector env put 15-20 % of the time in the
//! scheduler that way (`__sched_yield`, `finish_task_switch`, `try_to_wake_up`). Here the
//! caller steps chunks from the first moment, one helper per other thread of the pool joins
//! when it wakes, and a pass too small to share is done by the caller alone with no wake-up at
//! all.

use super::{Agent, CHUNK, CRITIC_DIM};
use autopilot::contract::ACT_DIM;
use std::any::Any;
use std::marker::PhantomData;
use std::sync::atomic::{AtomicPtr, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

/// One chunk's agents, actions and output rows.
pub(super) struct Chunk<'a> {
    pub(super) agents: &'a mut [Agent],
    /// Floats per agent in `obs` (the observation stack's width).
    pub(super) obs_width: usize,
    pub(super) actions: &'a [f32],
    pub(super) obs: &'a mut [f32],
    pub(super) cobs: &'a mut [f32],
    pub(super) final_cobs: &'a mut [f32],
    pub(super) reward: &'a mut [f32],
    pub(super) done: &'a mut [bool],
    pub(super) truncated: &'a mut [bool],
}

/// The step's buffers, handed out chunk by chunk, each chunk exactly once.
pub(super) struct Shards<'a> {
    n: usize,
    obs_width: usize,
    agents: *mut Agent,
    actions: *const f32,
    obs: *mut f32,
    cobs: *mut f32,
    final_cobs: *mut f32,
    reward: *mut f32,
    done: *mut bool,
    truncated: *mut bool,
    /// The chunks nobody has taken: `lo..hi`, as `lo << 32 | hi`.
    left: AtomicU64,
    _borrow: PhantomData<&'a mut [Agent]>,
}

// SAFETY: a `Shards` is the unique borrow of its buffers for 'a (built from `&mut` slices), and
// `claim` gives each chunk's disjoint sub-slices to one caller only (each successful exchange
// takes one index out of the range left, and an index never returns to it), so sharing it between threads shares no element. `Agent` is
// `Send` (the compiler checks it below), as are `f32` and `bool`.
unsafe impl Sync for Shards<'_> {}

const _: () = {
    const fn agents_are_send<T: Send>() {}
    agents_are_send::<Agent>();
};

impl<'a> Shards<'a> {
    /// The buffers of `n = agents.len()` agents; every other buffer must be `n` rows long.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn new(
        agents: &'a mut [Agent],
        actions: &'a [f32],
        obs_width: usize,
        obs: &'a mut [f32],
        cobs: &'a mut [f32],
        final_cobs: &'a mut [f32],
        reward: &'a mut [f32],
        done: &'a mut [bool],
        truncated: &'a mut [bool],
    ) -> Shards<'a> {
        let n = agents.len();
        assert_eq!(actions.len(), n * ACT_DIM, "actions");
        assert_eq!(obs.len(), n * obs_width, "obs");
        assert_eq!(cobs.len(), n * CRITIC_DIM, "cobs");
        assert_eq!(final_cobs.len(), n * CRITIC_DIM, "final_cobs");
        assert_eq!(reward.len(), n, "reward");
        assert_eq!(done.len(), n, "done");
        assert_eq!(truncated.len(), n, "truncated");
        assert!(
            n.div_ceil(CHUNK) < 1 << 32,
            "{n} agents: the range of chunks is two u32"
        );
        Shards {
            n,
            obs_width,
            agents: agents.as_mut_ptr(),
            actions: actions.as_ptr(),
            obs: obs.as_mut_ptr(),
            cobs: cobs.as_mut_ptr(),
            final_cobs: final_cobs.as_mut_ptr(),
            reward: reward.as_mut_ptr(),
            done: done.as_mut_ptr(),
            truncated: truncated.as_mut_ptr(),
            left: AtomicU64::new(n.div_ceil(CHUNK) as u64),
            _borrow: PhantomData,
        }
    }

    fn chunks(&self) -> usize {
        self.n.div_ceil(CHUNK)
    }

    /// The first (`front`) or the last chunk nobody has taken, if any.
    fn claim(&self, front: bool) -> Option<Chunk<'_>> {
        let mut cur = self.left.load(Ordering::Relaxed);
        let c = loop {
            let (lo, hi) = (cur >> 32, cur & 0xffff_ffff);
            if lo >= hi {
                return None;
            }
            let (c, new) = if front {
                (lo, (lo + 1) << 32 | hi)
            } else {
                (hi - 1, lo << 32 | (hi - 1))
            };
            match self
                .left
                .compare_exchange_weak(cur, new, Ordering::Relaxed, Ordering::Relaxed)
            {
                Ok(_) => break c as usize,
                Err(now) => cur = now,
            }
        };
        let lo = c * CHUNK;
        let len = CHUNK.min(self.n - lo);
        let (w, cd) = (self.obs_width, CRITIC_DIM);
        // SAFETY: chunk c (claimed here once: the exchange removed it from lo..hi, see `Sync`) covers rows lo..lo + len of
        // each buffer, within its length (checked in `new`), disjoint from every other chunk's
        // rows; the buffers stay borrowed for 'a, which outlives `&self`.
        unsafe {
            use std::slice::{from_raw_parts, from_raw_parts_mut};
            Some(Chunk {
                agents: from_raw_parts_mut(self.agents.add(lo), len),
                obs_width: w,
                actions: from_raw_parts(self.actions.add(lo * ACT_DIM), len * ACT_DIM),
                obs: from_raw_parts_mut(self.obs.add(lo * w), len * w),
                cobs: from_raw_parts_mut(self.cobs.add(lo * cd), len * cd),
                final_cobs: from_raw_parts_mut(self.final_cobs.add(lo * cd), len * cd),
                reward: from_raw_parts_mut(self.reward.add(lo), len),
                done: from_raw_parts_mut(self.done.add(lo), len),
                truncated: from_raw_parts_mut(self.truncated.add(lo), len),
            })
        }
    }

    /// Runs `f` on every chunk once: the calling thread from the front and up to one helper
    /// per other thread of rayon's pool from the back (no more helpers than there are chunks to
    /// share), each taking chunks until none is left. Returns when every chunk is done; a panic
    /// of `f` on any thread comes out here, after every helper has left.
    pub(super) fn run(&self, helpers: &Helpers, f: impl Fn(Chunk<'_>) + Sync) {
        let work = |front| {
            while let Some(c) = self.claim(front) {
                f(c);
            }
        };
        let wanted = rayon::current_num_threads()
            .saturating_sub(1)
            .min(self.chunks().saturating_sub(1));
        if wanted == 0 {
            work(true);
            return;
        }
        let back = || work(false);
        helpers.pass(wanted, &back, || work(true));
    }
}

/// Helpers from rayon's pool for the passes of one [`super::VecEnv`], which the caller never
/// waits for unless they have joined.
///
/// `rayon::scope` would do the sharing, but its caller waits for every task it spawned to have
/// run, so a helper woken after the caller has stepped every chunk still costs the caller its
/// wake-up (at 256 agents, about 50 us of work, two threads were slower than one). Here a pass
/// is open while the caller works: a helper that starts in time joins it (counted), one that
/// starts later finds it closed and leaves without touching it; the caller closes the pass and
/// waits only for those who joined, each at most one chunk away from done.
#[derive(Default)]
pub(super) struct Helpers(Arc<Door>);

#[derive(Default)]
struct Door {
    /// [`OPEN`] while a pass takes helpers, plus the number of helpers inside it.
    word: AtomicU64,
    /// The open pass's work for a helper: a pointer to the caller's `&(dyn Fn() + Sync)`.
    job: AtomicPtr<()>,
    /// Helpers spawned on rayon's pool that have not started yet (so that a busy pool never
    /// holds more than one pass's worth of them).
    pending: AtomicUsize,
    /// The first panic of a helper's work, for the caller to resume.
    panic: Mutex<Option<Box<dyn Any + Send>>>,
}

const OPEN: u64 = 1 << 63;

impl Helpers {
    /// Opens a pass whose helpers run `back`, makes sure `wanted` helpers are on their way,
    /// runs `front` on this thread, then closes the pass and waits for the helpers inside it.
    fn pass(&self, wanted: usize, back: &(dyn Fn() + Sync), front: impl FnOnce()) {
        let door = &*self.0;
        let job: &(dyn Fn() + Sync) = back;
        // No helper is inside (the last pass waited for them all) and none can enter before
        // the store of OPEN below (Release), which publishes the job to whoever enters.
        door.job.store(
            &job as *const &(dyn Fn() + Sync) as *mut (),
            Ordering::Relaxed,
        );
        // A helper's panic of a pass whose caller panicked too was not resumed: not this one's.
        door.panic.lock().unwrap_or_else(|e| e.into_inner()).take();
        door.word.store(OPEN, Ordering::Release);
        // Closes the pass and waits for the helpers inside, also when `front` panics: they
        // use this frame's `job` and the caller's buffers.
        struct Close<'a>(&'a Door);
        impl Drop for Close<'_> {
            fn drop(&mut self) {
                self.0.word.fetch_and(!OPEN, Ordering::Relaxed);
                // A helper inside is at most one chunk (a few us) from done, unless the OS took
                // its core: after a short spin, give the core away between looks, so that a
                // descheduled helper on this core can finish (a loaded or oversubscribed host).
                let mut spins = 0u32;
                while self.0.word.load(Ordering::Acquire) != 0 {
                    if spins < 256 {
                        spins += 1;
                        std::hint::spin_loop();
                    } else {
                        std::thread::yield_now();
                    }
                }
            }
        }
        let close = Close(door);
        let on_the_way = door.pending.load(Ordering::Relaxed);
        for _ in on_the_way..wanted {
            door.pending.fetch_add(1, Ordering::Relaxed);
            let door = Arc::clone(&self.0);
            rayon::spawn(move || door.help());
        }
        front();
        drop(close);
        if let Some(p) = door.panic.lock().unwrap_or_else(|e| e.into_inner()).take() {
            std::panic::resume_unwind(p);
        }
    }
}

impl Door {
    /// A helper's task: joins the open pass, if any, and does its work.
    fn help(&self) {
        self.pending.fetch_sub(1, Ordering::Relaxed);
        let mut cur = self.word.load(Ordering::Relaxed);
        loop {
            if cur & OPEN == 0 {
                return; // too late: the caller has done the pass (or none is open)
            }
            match self.word.compare_exchange_weak(
                cur,
                cur + 1,
                Ordering::Acquire,
                Ordering::Relaxed,
            ) {
                Ok(_) => break,
                Err(now) => cur = now,
            }
        }
        // Leaves the pass (Release: the caller then sees this helper's writes), panic or not.
        struct Leave<'a>(&'a AtomicU64);
        impl Drop for Leave<'_> {
            fn drop(&mut self) {
                self.0.fetch_sub(1, Ordering::Release);
            }
        }
        let _leave = Leave(&self.word);
        // SAFETY: inside an open pass (entered above, left by `_leave`), the caller's frame that
        // `job` points to is alive: `pass` closes and waits for every helper inside before it
        // returns or unwinds, and it stored `job` before opening (the Acquire above sees it).
        let job = unsafe { *(self.job.load(Ordering::Relaxed) as *const &(dyn Fn() + Sync)) };
        if let Err(p) = std::panic::catch_unwind(std::panic::AssertUnwindSafe(job)) {
            self.panic
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .get_or_insert(p);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TrainConfig;
    use crate::env::vec_env::{ResetMode, VecEnv};

    /// The hover task's environment of `n` agents.
    fn env_of(n: usize) -> VecEnv {
        let cfg =
            TrainConfig::from_toml_str(include_str!("../../../configs/hover.toml"), "hover.toml")
                .unwrap();
        VecEnv::new(&cfg, n, 1, ResetMode::Train).unwrap()
    }

    /// The step's buffers of `env`, as `VecEnv::step` cuts them.
    fn shards_of<'a>(env: &'a mut VecEnv, actions: &'a [f32]) -> Shards<'a> {
        Shards::new(
            &mut env.agents,
            actions,
            env.obs_width,
            &mut env.obs,
            &mut env.cobs,
            &mut env.final_cobs,
            &mut env.reward,
            &mut env.done,
            &mut env.truncated,
        )
    }

    /// Every agent's rows handed out exactly once, in chunks of at most CHUNK, whatever the
    /// number of agents (a last, shorter chunk included).
    #[test]
    fn every_row_is_handed_out_once() {
        for n in [1, 15, 16, 17, 40, 64] {
            let mut env = env_of(n);
            let w = env.obs_width;
            let actions = vec![0.0f32; n * ACT_DIM];
            let mut seen = vec![0u32; n];
            let seen_at = std::sync::Mutex::new(&mut seen);
            let shards = shards_of(&mut env, &actions);
            let base = env_agents_base(&shards);
            shards.run(&Helpers::default(), |c| {
                assert!(!c.agents.is_empty() && c.agents.len() <= CHUNK);
                let len = c.agents.len();
                assert_eq!(c.actions.len(), len * ACT_DIM);
                assert_eq!((c.obs_width, c.obs.len()), (w, len * w));
                assert_eq!(c.cobs.len(), len * CRITIC_DIM);
                assert_eq!(c.final_cobs.len(), len * CRITIC_DIM);
                assert_eq!(
                    (c.reward.len(), c.done.len(), c.truncated.len()),
                    (len, len, len)
                );
                let lo = (c.agents.as_ptr() as usize - base) / std::mem::size_of::<Agent>();
                let mut s = seen_at.lock().unwrap();
                for i in lo..lo + len {
                    s[i] += 1;
                }
            });
            assert!(seen.iter().all(|&k| k == 1), "{n} agents: {seen:?}");
        }
    }

    /// Taken from both ends in turn, the chunks come out front 0, 1, ... and back n-1, n-2, ...
    /// until they meet, each once.
    #[test]
    fn the_two_ends_meet_without_a_chunk_twice() {
        let n = 5 * CHUNK + 3; // six chunks, the last short
        let mut env = env_of(n);
        let actions = vec![0.0f32; n * ACT_DIM];
        let shards = shards_of(&mut env, &actions);
        let base = env_agents_base(&shards);
        let index =
            |c: &Chunk| (c.agents.as_ptr() as usize - base) / std::mem::size_of::<Agent>() / CHUNK;
        let mut order = Vec::new();
        let mut front = true;
        while let Some(c) = shards.claim(front) {
            order.push((front, index(&c), c.agents.len()));
            front = !front;
        }
        assert_eq!(
            order,
            [
                (true, 0, CHUNK),
                (false, 5, 3),
                (true, 1, CHUNK),
                (false, 4, CHUNK),
                (true, 2, CHUNK),
                (false, 3, CHUNK)
            ]
        );
        assert!(shards.claim(true).is_none() && shards.claim(false).is_none());
    }

    /// Many passes through one `Helpers`: each row once per pass whoever steps it, a panic of
    /// the work comes out of `run` (whichever thread hit it), and the next pass runs as before.
    #[test]
    fn passes_repeat_and_a_panic_comes_out_of_run() {
        let n = 64 * CHUNK;
        let mut env = env_of(n);
        let actions = vec![0.0f32; n * ACT_DIM];
        let helpers = Helpers::default();
        for pass in 0..300u32 {
            let shards = shards_of(&mut env, &actions);
            let boom = pass % 100 == 7;
            let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                shards.run(&helpers, |c| {
                    assert!(!boom, "the work's own panic");
                    for r in c.reward.iter_mut() {
                        *r += 1.0;
                    }
                })
            }));
            assert_eq!(result.is_err(), boom, "pass {pass}");
            assert_eq!(
                helpers.0.word.load(Ordering::Relaxed),
                0,
                "pass {pass}: closed, empty"
            );
        }
        let passes = 300.0 - 3.0;
        assert!(
            env.reward.iter().all(|&r| r == passes),
            "{:?}",
            &env.reward[..4]
        );
    }

    fn env_agents_base(s: &Shards) -> usize {
        s.agents as usize
    }
}

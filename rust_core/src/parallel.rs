//! The crate's one thread pool, and how a computation's work is shared over it. Every
//! parallel computation (the batch's tiles, the vector environment's chunks, the sweeps'
//! cases) is one [`Threads::run`]: tasks `0..n`, each run exactly once, on the calling thread
//! and on up to `threads - 1` workers. Which thread runs a task never changes its result.
//!
//! Sharing: the tasks are cut into one contiguous part per participant (at most
//! [`MAX_PARTS`]), claimed one at a time from the part's counter, each participant starting
//! with its own part: a thread runs the same tasks call after call (their data stay in its
//! cache), and takes over the rest of a part whose owner is late or busy.
//!
//! The pool: workers are started on demand (as many as the largest count asked for, less
//! the calling thread) and kept for the process. Rayon's scopes cost a worker wake-up and a
//! caller wake-up per call (tens of microseconds on a VM), as long as a whole 1024-pendulum
//! step; these workers instead spin for a short while after each job, so calls in a loop (one
//! step per call from Python) reach them in well under a microsecond, and park after that.
//! Up to [`SLOTS`] jobs from different calling threads run at once (two sweep chunks in
//! flight), a worker going on to the next open job when it runs out of tasks; a job submitted
//! while every slot is taken runs on its calling thread alone. A process forked after the
//! pool started gets a pool of its own.

use std::any::Any;
use std::cell::UnsafeCell;
use std::fmt;
use std::hint::spin_loop;
use std::marker::PhantomData;
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Mutex, OnceLock};
use std::thread::{self, Thread};
use std::time::{Duration, Instant};

/// Most threads a computation may ask for (more is a typo, not a machine).
pub const MAX_THREADS: usize = 1024;
/// Most parts the tasks of a run are cut into (one per participating thread).
pub const MAX_PARTS: usize = 16;
/// Jobs that can run on the pool at once.
pub const SLOTS: usize = 4;
/// How long an idle worker spins for the next job before it parks: long enough to bridge
/// the gap between two calls in a loop, short enough not to keep a core busy for nothing.
const SPIN: Duration = Duration::from_micros(200);
/// The "job open" bit of `Slot::state`; the low bits count the workers running it.
const OPEN: usize = 1 << (usize::BITS - 1);

/// Why a thread count was refused, or its workers could not be started.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ThreadsError {
    pub threads: usize,
    pub reason: String,
}

impl fmt::Display for ThreadsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "cannot start {} worker threads: {}",
            self.threads, self.reason
        )
    }
}

impl std::error::Error for ThreadsError {}

/// How many threads a computation runs on: the calling thread and `get() - 1` workers of the
/// pool (started by [`Threads::new`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Threads(usize);

impl Threads {
    /// The calling thread alone.
    pub const ONE: Threads = Threads(1);

    /// `requested` threads (None: one per core; 0 counts as 1), at most [`MAX_THREADS`], with
    /// the pool's workers for them started.
    pub fn new(requested: Option<usize>) -> Result<Self, ThreadsError> {
        let threads = requested
            .unwrap_or_else(|| thread::available_parallelism().map_or(1, |v| v.get()))
            .max(1);
        if threads > MAX_THREADS {
            return Err(ThreadsError {
                threads,
                reason: format!("at most {MAX_THREADS} threads"),
            });
        }
        if threads > 1 {
            pool().grow(threads - 1).map_err(|e| ThreadsError {
                threads,
                reason: e.to_string(),
            })?;
        }
        Ok(Threads(threads))
    }

    /// The thread count.
    pub fn get(self) -> usize {
        self.0
    }

    /// Runs `task(state, i)` once for every `i in 0..tasks` (see the module docs for how they
    /// are shared) and folds the results with `combine`, which must not depend on the order
    /// it is given them in (the tasks finish in any order). `state` is the running thread's
    /// own, made by `init` at its first task of the call. None when there are no tasks.
    /// Allocates nothing but what `init` and `task` do.
    pub fn run<S, R: Send>(
        self,
        tasks: usize,
        init: impl Fn() -> S + Sync,
        task: impl Fn(&mut S, usize) -> R + Sync,
        combine: impl Fn(R, R) -> R + Sync,
    ) -> Option<R> {
        let merge = |acc: Option<R>, r: R| match acc {
            Some(a) => Some(combine(a, r)),
            None => Some(r),
        };
        if self.0 <= 1 || tasks <= 1 {
            let mut state = None;
            return (0..tasks).fold(None, |acc, i| {
                merge(acc, task(state.get_or_insert_with(&init), i))
            });
        }
        let pool = pool();
        // Cannot fail for a count `new` started (only in a process forked since): then the
        // threads the pool has take part.
        let _ = pool.grow(self.0 - 1);
        let parts = self.0.min(tasks).min(MAX_PARTS);
        let part = |k: usize| k * tasks / parts..(k + 1) * tasks / parts;
        let next: [Counter; MAX_PARTS] = std::array::from_fn(|k| {
            Counter(AtomicUsize::new(if k < parts { part(k).start } else { 0 }))
        });
        let result = Mutex::new(None::<R>);
        let share = |me: usize| {
            let (mut state, mut mine) = (None, None);
            for k in (0..parts).map(|k| (k + me) % parts) {
                let end = part(k).end;
                loop {
                    let t = next[k].0.fetch_add(1, Ordering::Relaxed);
                    if t >= end {
                        break;
                    }
                    mine = merge(mine, task(state.get_or_insert_with(&init), t));
                }
            }
            if let Some(r) = mine {
                let mut all = result.lock().unwrap_or_else(|p| p.into_inner());
                *all = merge(all.take(), r);
            }
        };
        pool.run(self.0, &share);
        result.into_inner().unwrap_or_else(|p| p.into_inner())
    }

    /// [`Self::run`] over the parts of `parts` (a [`Rows`], or a tuple of them cut into the
    /// same number of parts): task `i` also gets part `i` of each, for itself alone.
    pub fn run_parts<P: Parts, S, R: Send>(
        self,
        parts: P,
        init: impl Fn() -> S + Sync,
        task: impl Fn(&mut S, usize, P::Part) -> R + Sync,
        combine: impl Fn(R, R) -> R + Sync,
    ) -> Option<R> {
        self.run(
            parts.count(),
            init,
            // SAFETY: `run` runs each index once, and `parts` was moved in: no part is handed
            // out twice.
            |s, i| task(s, i, unsafe { parts.part(i) }),
            combine,
        )
    }
}

/// A task counter on its own cache line (two threads claiming tasks from counters that share
/// one would pass the line back and forth on every claim).
#[repr(align(128))]
struct Counter(AtomicUsize);

/// Mutable data cut into parts, part `i` for task `i` of a [`Threads::run_parts`].
pub trait Parts: Sync {
    type Part;
    /// The number of parts.
    fn count(&self) -> usize;
    /// Part `i` (empty past the end).
    ///
    /// # Safety
    /// No part may be taken twice from one value.
    unsafe fn part(&self, i: usize) -> Self::Part;
}

/// A mutable slice in parts of `size` values (the last may be shorter).
pub struct Rows<'a, T> {
    ptr: *mut T,
    len: usize,
    size: usize,
    _borrow: PhantomData<&'a mut [T]>,
}

// SAFETY: the parts are disjoint `&mut [T]`, each handed to one thread (`Parts::part`).
unsafe impl<T: Send> Send for Rows<'_, T> {}
unsafe impl<T: Send> Sync for Rows<'_, T> {}

impl<'a, T> Rows<'a, T> {
    /// `rows` in parts of `size` (> 0) values.
    pub fn new(rows: &'a mut [T], size: usize) -> Self {
        assert!(size > 0, "Rows: a part must hold at least one value");
        Self {
            ptr: rows.as_mut_ptr(),
            len: rows.len(),
            size,
            _borrow: PhantomData,
        }
    }
}

impl<'a, T: Send> Parts for Rows<'a, T> {
    type Part = &'a mut [T];
    fn count(&self) -> usize {
        self.len.div_ceil(self.size)
    }
    unsafe fn part(&self, i: usize) -> &'a mut [T] {
        let start = i.saturating_mul(self.size).min(self.len);
        let end = start.saturating_add(self.size).min(self.len);
        // SAFETY: within the borrowed slice; disjoint from every other part, each taken once
        // (the function's contract).
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(start), end - start) }
    }
}

macro_rules! parts_tuple {
    ($($p:ident $i:tt),+) => {
        /// Parts of several values together; the count is the first's.
        impl<$($p: Parts),+> Parts for ($($p,)+) {
            type Part = ($($p::Part,)+);
            fn count(&self) -> usize {
                self.0.count()
            }
            unsafe fn part(&self, i: usize) -> Self::Part {
                // SAFETY: the caller's contract, for each member.
                unsafe { ($(self.$i.part(i),)+) }
            }
        }
    };
}
parts_tuple!(A 0);
parts_tuple!(A 0, B 1);
parts_tuple!(A 0, B 1, C 2);
parts_tuple!(A 0, B 1, C 2, D 3);
parts_tuple!(A 0, B 1, C 2, D 3, E 4);
parts_tuple!(A 0, B 1, C 2, D 3, E 4, F 5);
parts_tuple!(A 0, B 1, C 2, D 3, E 4, F 5, G 6);
parts_tuple!(A 0, B 1, C 2, D 3, E 4, F 5, G 6, H 7);

type Job = &'static (dyn Fn(usize) + Sync);

/// One job's place in the pool.
struct Slot {
    /// OPEN while workers may join; the low bits count the workers running the job.
    state: AtomicUsize,
    /// Held by the submitting thread from taking the slot until it is drained and cleared.
    taken: AtomicBool,
    /// The job, its thread count (workers 1..threads may join) and its ticket (unique).
    job: UnsafeCell<Option<(Job, usize, u64)>>,
    /// A worker's panic in the job, raised again on the submitting thread.
    panic: Mutex<Option<Box<dyn Any + Send>>>,
}

// SAFETY: `job` is written only by the submitting thread while no worker can hold it
// (state == 0: closed, none active) and read only by workers that joined while it was open
// (the Release store of OPEN after the write, the Acquire CAS of the join).
unsafe impl Sync for Slot {}

struct Pool {
    /// The process that started the workers.
    pid: u32,
    generation: AtomicU64,
    tickets: AtomicU64,
    slots: [Slot; SLOTS],
    /// Workers started: ids 1..=started, their handles at id - 1.
    started: AtomicUsize,
    handles: Box<[OnceLock<Thread>]>,
    grow: Mutex<()>,
}

/// The pool of this process (a fresh one, without workers, in a process forked since the
/// last was made: the parent's workers do not exist in the child).
fn pool() -> &'static Pool {
    static POOL: AtomicPtr<Pool> = AtomicPtr::new(std::ptr::null_mut());
    let pid = std::process::id();
    loop {
        let p = POOL.load(Ordering::Acquire);
        // SAFETY: pools are leaked, never freed: a non-null pointer stays valid.
        if let Some(pool) = unsafe { p.as_ref() } {
            if pool.pid == pid {
                return pool;
            }
        }
        let fresh = Box::into_raw(Box::new(Pool::new(pid)));
        match POOL.compare_exchange(p, fresh, Ordering::AcqRel, Ordering::Acquire) {
            // SAFETY: just made, and leaked from here on (as is a forked parent's pool).
            Ok(_) => return unsafe { &*fresh },
            // Another thread installed one first; ours never started a worker.
            // SAFETY: `fresh` came from `Box::into_raw` above and was never shared.
            Err(_) => drop(unsafe { Box::from_raw(fresh) }),
        }
    }
}

impl Pool {
    fn new(pid: u32) -> Self {
        Self {
            pid,
            generation: AtomicU64::new(0),
            tickets: AtomicU64::new(0),
            slots: std::array::from_fn(|_| Slot {
                state: AtomicUsize::new(0),
                taken: AtomicBool::new(false),
                job: UnsafeCell::new(None),
                panic: Mutex::new(None),
            }),
            started: AtomicUsize::new(0),
            handles: (0..MAX_THREADS).map(|_| OnceLock::new()).collect(),
            grow: Mutex::new(()),
        }
    }

    /// Starts workers until there are `workers` (at most MAX_THREADS - 1).
    fn grow(&'static self, workers: usize) -> std::io::Result<()> {
        let workers = workers.min(MAX_THREADS - 1);
        if self.started.load(Ordering::Acquire) >= workers {
            return Ok(());
        }
        let _guard = self.grow.lock().unwrap_or_else(|p| p.into_inner());
        loop {
            let id = self.started.load(Ordering::Relaxed) + 1;
            if id > workers {
                return Ok(());
            }
            // Detached: a worker lives as long as the process.
            let h = thread::Builder::new()
                .name(format!("rotpen-worker-{id}"))
                .spawn(move || self.work(id))?;
            let _ = self.handles[id - 1].set(h.thread().clone());
            self.started.store(id, Ordering::Release);
        }
    }

    /// Runs `f(0)` on the calling thread and `f(i)` on each worker `i < threads` that joins
    /// in time, and returns when every run has finished (raising a worker's panic here). `f`
    /// may run on any number of workers, or only here: it must claim its work.
    fn run(&self, threads: usize, f: &(dyn Fn(usize) + Sync)) {
        let Some(slot) = self.slots.iter().find(|s| {
            s.taken
                .compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed)
                .is_ok()
        }) else {
            f(0);
            return;
        };
        let ticket = self.tickets.fetch_add(1, Ordering::Relaxed);
        // SAFETY: a taken slot is closed and drained (state == 0), so no worker reads `job`;
        // the lifetime is erased only until the drain below.
        unsafe {
            let job = std::mem::transmute::<&(dyn Fn(usize) + Sync), Job>(f);
            *slot.job.get() = Some((job, threads, ticket));
        }
        slot.state.store(OPEN, Ordering::Release);
        self.generation.fetch_add(1, Ordering::Release);
        let workers = self.started.load(Ordering::Acquire).min(threads - 1);
        for h in self.handles[..workers].iter().filter_map(OnceLock::get) {
            h.unpark();
        }
        // The job must be closed and drained before this frame (which `f` borrows) unwinds.
        let here = catch_unwind(AssertUnwindSafe(|| f(0)));
        // Close the job to new workers, then wait for those running it: the work is claimed
        // already, so this is the tail of at most one task each.
        slot.state.fetch_and(!OPEN, Ordering::AcqRel);
        let mut spins = 0u32;
        while slot.state.load(Ordering::Acquire) != 0 {
            // A worker preempted mid-task: let it have the core.
            spins = spins.saturating_add(1);
            if spins < 256 {
                spin_loop();
            } else {
                thread::yield_now();
            }
        }
        // SAFETY: closed and drained: no worker holds the job.
        unsafe { *slot.job.get() = None };
        let panic = slot.panic.lock().unwrap_or_else(|p| p.into_inner()).take();
        slot.taken.store(false, Ordering::Release);
        if let Some(p) = panic {
            resume_unwind(p);
        }
        if let Err(p) = here {
            resume_unwind(p);
        }
    }

    fn work(&self, id: usize) {
        // The ticket of the last job run from each slot: each job is joined once.
        let mut done = [u64::MAX; SLOTS];
        let mut idle = Instant::now();
        loop {
            let seen = self.generation.load(Ordering::Acquire);
            if self.join_open(id, &mut done) {
                idle = Instant::now();
                continue;
            }
            let mut spins = 0u32;
            while self.generation.load(Ordering::Acquire) == seen {
                spins = spins.wrapping_add(1);
                if !spins.is_multiple_of(64) {
                    spin_loop();
                } else if idle.elapsed() < SPIN {
                    // Give the core away if anything else wants it: on a busy machine the
                    // caller itself may be waiting for this core.
                    thread::yield_now();
                } else {
                    thread::park();
                }
            }
        }
    }

    /// Runs, one after another, every open job this worker may join and has not run: whether
    /// it ran any.
    fn join_open(&self, id: usize, done: &mut [u64; SLOTS]) -> bool {
        let mut ran = false;
        for (slot, last) in self.slots.iter().zip(done.iter_mut()) {
            let mut s = slot.state.load(Ordering::Acquire);
            while s & OPEN != 0 {
                match slot.state.compare_exchange_weak(
                    s,
                    s + 1,
                    Ordering::AcqRel,
                    Ordering::Acquire,
                ) {
                    Ok(_) => {
                        // SAFETY: joined while open: the job stays valid until we leave.
                        if let Some((job, threads, ticket)) = unsafe { *slot.job.get() } {
                            if id < threads && ticket != *last {
                                *last = ticket;
                                ran = true;
                                if let Err(p) = catch_unwind(AssertUnwindSafe(|| job(id))) {
                                    *slot.panic.lock().unwrap_or_else(|p| p.into_inner()) = Some(p);
                                }
                            }
                        }
                        slot.state.fetch_sub(1, Ordering::Release);
                        break;
                    }
                    Err(now) => s = now,
                }
            }
        }
        ran
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_task_runs_once_whatever_the_thread_count() {
        for threads in [1, 2, 3, 5] {
            let t = Threads::new(Some(threads)).unwrap();
            for tasks in [0, 1, 2, 7, 100, 1000] {
                let mut hits = vec![0u32; tasks];
                let sum = t.run_parts(
                    Rows::new(&mut hits, 1),
                    || (),
                    |_, i, h| {
                        h[0] += 1;
                        i
                    },
                    |a, b| a + b,
                );
                assert_eq!(sum, (tasks > 0).then(|| tasks * (tasks - 1) / 2));
                assert!(hits.iter().all(|&h| h == 1), "{threads} {tasks}");
            }
        }
        assert!(Threads::new(Some(MAX_THREADS + 1)).is_err());
        assert_eq!(Threads::new(Some(0)).unwrap(), Threads::ONE);
    }

    #[test]
    fn concurrent_and_nested_runs_finish() {
        let t = Threads::new(Some(3)).unwrap();
        let total = |n: usize| t.run(n, || (), |_, i| i as u64, |a, b| a + b).unwrap();
        thread::scope(|s| {
            let hs: Vec<_> = (0..6)
                .map(|k| s.spawn(move || (0..200).map(|_| total(500 + k)).sum::<u64>()))
                .collect();
            for (k, h) in hs.into_iter().enumerate() {
                let n = 500 + k as u64;
                assert_eq!(h.join().unwrap(), 200 * n * (n - 1) / 2);
            }
        });
        // A task that runs a job itself (on a worker, or here).
        let nested = t.run(8, || (), |_, _| total(100), |a, b| a + b).unwrap();
        assert_eq!(nested, 8 * 4950);
    }

    #[test]
    fn a_panic_in_a_task_reaches_the_caller_and_the_pool_survives() {
        let t = Threads::new(Some(2)).unwrap();
        let r = catch_unwind(|| t.run(64, || (), |_, i| assert!(i != 40, "task 40"), |_, _| ()));
        assert!(r.is_err());
        assert_eq!(t.run(10, || (), |_, i| i, |a, b| a + b), Some(45));
    }
}

//! A team of threads that stays awake through a step's stages.
//!
//! A step runs three or four short parallel loops (the half-step, the forces, the
//! gathering of the forces between blocks, the final half-step unless it is deferred,
//! now and then the neighbour rebuild's passes) separated by short serial parts. Under
//! rayon the second thread fell asleep in those gaps and had to be woken by the kernel
//! for every loop: on the 3D bench pile at two threads, waking and sleeping took about a
//! tenth of the time (`perf`: `try_to_wake_up`, `futex_wait`). The team's workers wait
//! for the next loop by spinning, then yielding, and sleep only after a quiet spell
//! (`YIELD_FOR`), as MPI ranks and OpenMP's active wait policy do.
//!
//! A loop is a number of blocks. Each thread of the team owns a run of them, cut by what
//! the blocks cost the last times ([`Costs`]) or evenly, the same run in every loop of
//! that kind, so that a thread finds in its own cache the grains it moved, and computed
//! the forces of, the stage before; a thread done with its run takes the blocks left at
//! the far end of the others', so that the blocks a thread owns stay mostly its own.
//! Which thread runs a block depends on timing, but what a block computes does not.
//! Results that depend only on the blocks (every caller here: per-block outputs,
//! reductions in block order) are the same for any number of threads.
//!
//! Each thread that drives a simulation gets its own team, sized to rayon's current
//! thread count (`--threads`), so a step inside `pool.install` keeps the pool's size.

use std::any::Any;
use std::cell::{Cell, RefCell};
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long an idle worker spins on the gate before it starts yielding its core.
const SPIN_FOR: Duration = Duration::from_micros(20);
/// How long an idle worker yields before it sleeps. A step of the 3D bench pile takes
/// about a millisecond and its serial gaps a few tens of microseconds, so a worker that
/// has seen no loop for this long is between runs, not between stages.
const YIELD_FOR: Duration = Duration::from_micros(500);

/// The gate word: the loop's number in the high 32 bits, whether it still takes workers
/// in bit 31, and how many workers are inside it in the low bits.
const OPEN: u64 = 1 << 31;
const INSIDE: u64 = OPEN - 1;

fn epoch(gate: u64) -> u64 {
    gate >> 32
}

/// A loop body with its lifetime erased; valid while its loop is open or has workers
/// inside (the leader waits for both to end before it returns).
#[derive(Clone, Copy)]
struct Job {
    body: *const (dyn Fn(usize) + Sync),
}

/// What is left of a thread's run of blocks, `front..back` packed as `front << 32 |
/// back`, alone on its cache line so that two threads taking blocks from their own runs
/// do not contend for one line.
#[repr(align(128))]
struct Run(AtomicU64);

impl Run {
    fn set(&self, r: std::ops::Range<usize>) {
        self.0
            .store(((r.start as u64) << 32) | r.end as u64, Ordering::Relaxed);
    }

    /// Takes the block at the front (the owner) or at the back (a thief), if any is left.
    fn take(&self, front: bool) -> Option<usize> {
        let mut w = self.0.load(Ordering::Relaxed);
        loop {
            let (lo, hi) = (w >> 32, w & 0xffff_ffff);
            if lo >= hi {
                return None;
            }
            let (next, b) = if front {
                (((lo + 1) << 32) | hi, lo)
            } else {
                ((lo << 32) | (hi - 1), hi - 1)
            };
            match self
                .0
                .compare_exchange_weak(w, next, Ordering::Relaxed, Ordering::Relaxed)
            {
                Ok(_) => return Some(b as usize),
                Err(now) => w = now,
            }
        }
    }
}

struct Shared {
    gate: AtomicU64,
    /// Written by the leader before it opens the gate, read by workers that got in.
    job: std::cell::UnsafeCell<Option<Job>>,
    /// What is left of each thread's run (leader first).
    next: Vec<Run>,
    panic: Mutex<Option<Box<dyn Any + Send>>>,
    sleepers: AtomicUsize,
    lock: Mutex<()>,
    wake: Condvar,
    stop: AtomicBool,
}

// SAFETY: `job` is written only by the leader while no worker is inside (the gate is
// closed and empty) and read only by workers inside; the gate's release/acquire orders
// the two.
unsafe impl Sync for Shared {}
unsafe impl Send for Shared {}

/// A leader's team: `threads - 1` workers besides the leader.
pub struct Team {
    shared: Arc<Shared>,
    workers: Vec<JoinHandle<()>>,
}

thread_local! {
    /// This thread's team, when it leads one.
    static TEAM: RefCell<Option<Team>> = const { RefCell::new(None) };
    /// Set on team workers and while a leader runs a loop: a loop started from inside a
    /// loop's block runs on its own thread.
    static BUSY: Cell<bool> = const { Cell::new(false) };
}

impl Team {
    /// A team of `threads` threads in all, the caller included.
    pub fn new(threads: usize) -> Team {
        let shared = Arc::new(Shared {
            gate: AtomicU64::new(0),
            job: std::cell::UnsafeCell::new(None),
            next: (0..threads.max(1))
                .map(|_| Run(AtomicU64::new(0)))
                .collect(),
            panic: Mutex::new(None),
            sleepers: AtomicUsize::new(0),
            lock: Mutex::new(()),
            wake: Condvar::new(),
            stop: AtomicBool::new(false),
        });
        let workers = (1..threads.max(1))
            .map(|k| {
                let s = shared.clone();
                std::thread::Builder::new()
                    .name(format!("heapflow-team-{k}"))
                    .spawn(move || work(&s, k))
                    .expect("cannot start a worker thread")
            })
            .collect();
        Team { shared, workers }
    }

    /// Threads in the team, the leader included.
    pub fn threads(&self) -> usize {
        self.workers.len() + 1
    }

    /// Runs `body(b)` once for every `b` in `0..blocks`, over the team; returns when all
    /// have run. A panic in a block is re-raised here after the other blocks stopped.
    /// `weight`: the work of each block, for cutting the threads' runs (equal numbers of
    /// blocks without it).
    pub fn run(&self, blocks: usize, weight: Option<&[u64]>, body: &(dyn Fn(usize) + Sync)) {
        if self.workers.is_empty() || blocks < 2 {
            (0..blocks).for_each(body);
            return;
        }
        assert!(blocks < 1 << 32, "a loop of {blocks} blocks");
        let s = &*self.shared;
        // A panic left from a loop whose leader panicked itself is not this loop's.
        s.panic.lock().unwrap_or_else(|p| p.into_inner()).take();
        // SAFETY: the previous loop ended with the gate closed and empty, so no worker
        // reads `job`; the erased lifetime outlives every use, since `Close` waits for
        // the workers to leave before this returns (or unwinds).
        unsafe {
            let body: *const (dyn Fn(usize) + Sync + '_) = body;
            *s.job.get() = Some(Job {
                body: std::mem::transmute::<
                    *const (dyn Fn(usize) + Sync + '_),
                    *const (dyn Fn(usize) + Sync + 'static),
                >(body),
            });
        }
        let threads = s.next.len();
        match weight {
            None => {
                for (t, r) in s.next.iter().enumerate() {
                    r.set(t * blocks / threads..(t + 1) * blocks / threads);
                }
            }
            Some(weight) => {
                // Thread t's run starts at the first block whose preceding work reaches
                // t/threads of the total.
                let total: u64 = weight.iter().sum();
                let (mut t, mut done, mut start) = (1, 0u64, 0);
                for (b, &w) in weight.iter().enumerate().take(blocks) {
                    while t < threads && done * threads as u64 >= t as u64 * total {
                        s.next[t - 1].set(start..b);
                        (start, t) = (b, t + 1);
                    }
                    done += w;
                }
                for r in &s.next[t - 1..] {
                    r.set(start..blocks);
                    start = blocks;
                }
            }
        }
        let e = (epoch(s.gate.load(Ordering::Relaxed)) + 1) & 0xffff_ffff;
        s.gate.store((e << 32) | OPEN, Ordering::SeqCst);
        if s.sleepers.load(Ordering::SeqCst) > 0 {
            let _g = s.lock.lock().unwrap_or_else(|p| p.into_inner());
            s.wake.notify_all();
        }
        let close = Close(s);
        take_blocks(s, 0, body);
        drop(close);
        if let Some(p) = s.panic.lock().unwrap_or_else(|p| p.into_inner()).take() {
            resume_unwind(p);
        }
    }
}

/// Closes the gate and waits for the workers inside to leave, also when the leader's own
/// block panicked: the workers must be done with the body before it goes away.
struct Close<'a>(&'a Shared);

impl Drop for Close<'_> {
    fn drop(&mut self) {
        let s = self.0;
        s.gate.fetch_and(!OPEN, Ordering::AcqRel);
        let mut spins = 0u32;
        while s.gate.load(Ordering::Acquire) & INSIDE != 0 {
            spins += 1;
            if spins < 1 << 12 {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
    }
}

/// Thread `me` takes the blocks of its own run from the front, then those left in the
/// others' runs from the back, until none are left.
fn take_blocks(s: &Shared, me: usize, body: &(dyn Fn(usize) + Sync)) {
    let threads = s.next.len();
    for k in 0..threads {
        let run = &s.next[(me + k) % threads];
        while let Some(b) = run.take(k == 0) {
            body(b);
        }
    }
}

/// A worker's life: wait for a loop, join it while it is open, take blocks, leave.
fn work(s: &Shared, me: usize) {
    BUSY.with(|b| b.set(true));
    let mut seen = 0u64;
    loop {
        let Some(mut g) = wait_for_loop(s, seen) else {
            return;
        };
        seen = epoch(g);
        let joined = loop {
            if epoch(g) != seen || g & OPEN == 0 {
                break false;
            }
            match s
                .gate
                .compare_exchange_weak(g, g + 1, Ordering::Acquire, Ordering::Relaxed)
            {
                Ok(_) => break true,
                Err(now) => g = now,
            }
        };
        if !joined {
            continue;
        }
        // SAFETY: inside an open loop the job is set and its body alive (see `Job`).
        let job = unsafe { (*s.job.get()).expect("an open loop has a job") };
        let body = unsafe { &*job.body };
        if let Err(p) = catch_unwind(AssertUnwindSafe(|| take_blocks(s, me, body))) {
            // Stop handing out blocks and let the leader re-raise it.
            for r in &s.next {
                r.set(0..0);
            }
            s.panic
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .get_or_insert(p);
        }
        s.gate.fetch_sub(1, Ordering::Release);
    }
}

/// Waits until a loop after `seen` has begun (its gate word) or the team stops (None):
/// spinning, then yielding, then asleep.
fn wait_for_loop(s: &Shared, seen: u64) -> Option<u64> {
    let mut since = Instant::now();
    let mut polls = 0u32;
    loop {
        if s.stop.load(Ordering::Acquire) {
            return None;
        }
        let g = s.gate.load(Ordering::Acquire);
        if epoch(g) != seen {
            return Some(g);
        }
        polls = polls.wrapping_add(1);
        // Reading the clock costs more than a poll: look at it now and then.
        if !polls.is_multiple_of(64) {
            std::hint::spin_loop();
            continue;
        }
        let idle = since.elapsed();
        if idle < SPIN_FOR {
            std::hint::spin_loop();
        } else if idle < SPIN_FOR + YIELD_FOR {
            std::thread::yield_now();
        } else {
            let mut guard = s.lock.lock().unwrap_or_else(|p| p.into_inner());
            s.sleepers.fetch_add(1, Ordering::SeqCst);
            while epoch(s.gate.load(Ordering::SeqCst)) == seen && !s.stop.load(Ordering::SeqCst) {
                guard = s.wake.wait(guard).unwrap_or_else(|p| p.into_inner());
            }
            s.sleepers.fetch_sub(1, Ordering::SeqCst);
            drop(guard);
            since = Instant::now();
        }
    }
}

impl Drop for Team {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        {
            let _g = self.shared.lock.lock().unwrap_or_else(|p| p.into_inner());
            self.shared.wake.notify_all();
        }
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}

/// Runs `body(b)` for every `b` in `0..blocks` over this thread's team, sized to rayon's
/// current thread count; on this thread alone when that is one, or when called from
/// inside a block.
pub fn for_blocks(blocks: usize, body: impl Fn(usize) + Sync) {
    for_blocks_by(blocks, None, body)
}

/// As [`for_blocks`], the threads' runs cut to equal shares of `weight` (the work of
/// each block; equal numbers of blocks when `None`).
fn for_blocks_by(blocks: usize, weight: Option<&[u64]>, body: impl Fn(usize) + Sync) {
    if !shared(blocks) {
        (0..blocks).for_each(body);
        return;
    }
    let threads = rayon::current_num_threads();
    TEAM.with(|t| {
        let mut t = t.borrow_mut();
        if t.as_ref().is_none_or(|t| t.threads() != threads) {
            // The old team (another size) stops before the new one starts.
            *t = None;
            *t = Some(Team::new(threads));
        }
        BUSY.with(|b| b.set(true));
        struct Unbusy;
        impl Drop for Unbusy {
            fn drop(&mut self) {
                BUSY.with(|b| b.set(false));
            }
        }
        let _unbusy = Unbusy;
        t.as_ref().expect("just made").run(blocks, weight, &body);
    });
}

/// Whether a loop of `blocks` blocks started here would be shared by threads.
fn shared(blocks: usize) -> bool {
    rayon::current_num_threads() > 1 && blocks > 1 && !BUSY.with(|b| b.get())
}

/// `f(b)` for every block `b` in `0..blocks`, over the team, in block order.
pub fn map_blocks<T: Send>(blocks: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    map_blocks_by(blocks, None, f)
}

/// As [`map_blocks`], cut as [`for_blocks_by`].
fn map_blocks_by<T: Send>(
    blocks: usize,
    weight: Option<&[u64]>,
    f: impl Fn(usize) -> T + Sync,
) -> Vec<T> {
    let mut out: Vec<Option<T>> = (0..blocks).map(|_| None).collect();
    let slots = Disjoint::new(&mut out);
    // SAFETY: block b writes slot b only, and every block runs once.
    for_blocks_by(blocks, weight, |b| *unsafe { slots.at(b) } = Some(f(b)));
    out.into_iter()
        .map(|v| v.expect("every block ran"))
        .collect()
}

/// Folds the blocks' results `f(b)` in block order with `reduce`: the same result for
/// any number of threads, whatever `reduce` is.
pub fn fold_blocks<T: Send>(
    blocks: usize,
    f: impl Fn(usize) -> T + Sync,
    identity: T,
    reduce: impl Fn(T, T) -> T,
) -> T {
    map_blocks(blocks, f).into_iter().fold(identity, reduce)
}

/// What each block of one loop cost the last times it ran [ns, smoothed], for cutting
/// the threads' runs of the next loop of that kind ([`fold_blocks_costed`]). Which
/// blocks are dear shifts slowly (the pile's dense bottom, its sparse rim), so the cut
/// follows it; it decides only which thread runs a block, never what the block computes.
#[derive(Clone, Debug, Default)]
pub struct Costs {
    /// The smoothed costs the runs are cut by.
    smoothed: Vec<u64>,
    /// What each block took in the loop now running.
    now: Vec<u64>,
}

/// As [`fold_blocks`], the threads' runs cut to equal shares of what the blocks cost the
/// last times (`costs`, updated here), when more than one thread runs them.
pub fn fold_blocks_costed<T: Send>(
    blocks: usize,
    costs: &mut Costs,
    f: impl Fn(usize) -> T + Sync,
    identity: T,
    reduce: impl Fn(T, T) -> T,
) -> T {
    if !shared(blocks) {
        return (0..blocks).map(f).fold(identity, reduce);
    }
    let Costs { smoothed, now } = costs;
    if smoothed.len() != blocks {
        smoothed.clear();
        smoothed.resize(blocks, 1);
    }
    now.resize(blocks, 0);
    let took = Disjoint::new(now);
    let r = map_blocks_by(blocks, Some(smoothed), |b| {
        let t0 = Instant::now();
        let r = f(b);
        // SAFETY: block b writes its own slot only, and runs once.
        *unsafe { took.at(b) } = t0.elapsed().as_nanos().min(u64::MAX as u128) as u64;
        r
    });
    for (c, &ns) in smoothed.iter_mut().zip(now.iter()) {
        *c = (*c + ns).div_ceil(2);
    }
    r.into_iter().fold(identity, reduce)
}

/// Runs `f(c, chunk)` for every chunk `c` of `chunk` elements of `out`, over the team.
pub fn for_chunks_mut<T: Send>(out: &mut [T], chunk: usize, f: impl Fn(usize, &mut [T]) + Sync) {
    let chunk = chunk.max(1);
    let n = out.len();
    let view = Disjoint::new(out);
    for_blocks(n.div_ceil(chunk), |c| {
        // SAFETY: the chunks are disjoint ranges of `out`, each taken by one block.
        f(c, unsafe {
            view.slice(c * chunk..((c + 1) * chunk).min(n))
        });
    });
}

/// A raw view of an array whose disjoint parts the blocks of a loop write: each block
/// takes only elements that no other block reads or writes while the loop runs, and the
/// array outlives the loop.
pub(crate) struct Disjoint<T>(*mut T);

impl<T> Clone for Disjoint<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for Disjoint<T> {}
// SAFETY: see the type's contract, which every use keeps.
unsafe impl<T: Send> Send for Disjoint<T> {}
unsafe impl<T: Send> Sync for Disjoint<T> {}

impl<T> Disjoint<T> {
    pub(crate) fn new(a: &mut [T]) -> Self {
        Disjoint(a.as_mut_ptr())
    }

    /// Elements `r`.
    /// SAFETY: `r` is in bounds and no other live reference covers it.
    #[allow(clippy::mut_from_ref)]
    #[inline(always)]
    pub(crate) unsafe fn slice(&self, r: std::ops::Range<usize>) -> &mut [T] {
        unsafe { std::slice::from_raw_parts_mut(self.0.add(r.start), r.len()) }
    }

    /// Element `i`.
    /// SAFETY: `i` is in bounds and no other live reference covers it.
    #[allow(clippy::mut_from_ref)]
    #[inline(always)]
    pub(crate) unsafe fn at(&self, i: usize) -> &mut T {
        unsafe { &mut *self.0.add(i) }
    }

    /// A raw pointer to the first element, for loops that index it themselves.
    #[inline(always)]
    pub(crate) fn base(&self) -> *mut T {
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU32;

    fn in_pool<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
        crate::par::pool::in_pool(threads, f).unwrap()
    }

    #[test]
    fn every_block_runs_once_for_any_thread_count() {
        for threads in [1, 2, 3, 4] {
            in_pool(threads, || {
                for blocks in [0, 1, 2, 3, 17, 1000] {
                    // Many loops back to back, as steps are: a worker late for one loop
                    // must not run blocks of the next twice or miss them.
                    // Runs cut evenly, by uneven work, and by no work at all.
                    let uneven: Vec<u64> = (0..blocks)
                        .map(|b: usize| b as u64 % 3 * 100 + u64::from(b.is_multiple_of(7)))
                        .collect();
                    let nothing = vec![0u64; blocks];
                    let cuts = [None, Some(&uneven[..]), Some(&nothing[..])];
                    for (round, cut) in (0..300).zip(cuts.iter().cycle()) {
                        let hits: Vec<AtomicU32> = (0..blocks).map(|_| AtomicU32::new(0)).collect();
                        for_blocks_by(blocks, *cut, |b| {
                            hits[b].fetch_add(1, Ordering::Relaxed);
                        });
                        assert!(
                            hits.iter().all(|h| h.load(Ordering::Relaxed) == 1),
                            "{threads} threads, {blocks} blocks, round {round}"
                        );
                    }
                }
            });
        }
    }

    #[test]
    fn map_and_fold_are_in_block_order() {
        let v = in_pool(2, || map_blocks(100, |b| b * 3));
        assert_eq!(v, (0..100).map(|b| b * 3).collect::<Vec<_>>());
        // Subtraction is not associative: only the block order gives this.
        let f = in_pool(2, || fold_blocks(50, |b| b as i64, 1000, |a, b| a - b));
        assert_eq!(f, 1000 - (0..50).sum::<i64>());
    }

    /// Runs a loop of two blocks on a team of two, after a pause of `idle`, in which
    /// block 0 waits for block 1 to have started: it can only end when the worker takes
    /// block 1 while the caller is still in block 0. Returns whether it did (the wait is
    /// bounded at 60 s, for a team that never wakes; it is no measure of speed).
    fn the_worker_takes_a_block(idle: Duration) -> bool {
        let started = std::sync::atomic::AtomicBool::new(false);
        let seen = std::sync::atomic::AtomicBool::new(false);
        in_pool(2, || {
            // Warm the team up, then leave it idle.
            for_blocks(4, |_| {});
            std::thread::sleep(idle);
            for_blocks(2, |b| {
                if b == 1 {
                    started.store(true, Ordering::Release);
                    return;
                }
                let t0 = std::time::Instant::now();
                while !started.load(Ordering::Acquire) {
                    if t0.elapsed() > Duration::from_secs(60) {
                        return;
                    }
                    std::thread::yield_now();
                }
                seen.store(true, Ordering::Release);
            });
        });
        seen.load(Ordering::Acquire)
    }

    #[test]
    fn workers_take_part() {
        assert!(the_worker_takes_a_block(Duration::ZERO));
    }

    #[test]
    fn a_sleeping_worker_wakes_for_the_next_loop() {
        // Past the spin and yield phases, the worker has gone to sleep (on a machine
        // slow to schedule it, it may still be yielding: the check holds either way).
        let idle = SPIN_FOR + YIELD_FOR + Duration::from_millis(5);
        assert!(the_worker_takes_a_block(idle));
    }

    #[test]
    fn a_panic_in_a_block_reaches_the_caller_and_the_team_goes_on() {
        in_pool(2, || {
            for bad in [0usize, 5, 9] {
                let r = catch_unwind(AssertUnwindSafe(|| {
                    for_blocks(10, |b| {
                        std::thread::sleep(Duration::from_micros(200));
                        if b == bad {
                            panic!("block {b} failed");
                        }
                    })
                }));
                let msg = r.expect_err("the panic is re-raised");
                let msg = msg.downcast_ref::<String>().cloned().unwrap_or_default();
                assert_eq!(msg, format!("block {bad} failed"));
                let hits = AtomicU32::new(0);
                for_blocks(10, |_| {
                    hits.fetch_add(1, Ordering::Relaxed);
                });
                assert_eq!(hits.load(Ordering::Relaxed), 10);
            }
        });
    }

    #[test]
    fn a_loop_inside_a_block_runs_on_its_thread() {
        let total = AtomicU32::new(0);
        in_pool(2, || {
            for_blocks(4, |_| {
                for_blocks(3, |_| {
                    total.fetch_add(1, Ordering::Relaxed);
                });
            });
        });
        assert_eq!(total.load(Ordering::Relaxed), 12);
    }
}

//! The one fork-safe way every part of safenav runs parallel work (the controller,
//! pillarisation, the simulator's terrain and LiDAR).
//!
//! A forked child (a torch DataLoader worker, `multiprocessing` or gymnasium's
//! `AsyncVectorEnv` with the Linux default `fork`) inherits a rayon pool's
//! bookkeeping but none of its threads: the first job it queues waits forever. As
//! tokenizers does, each pool remembers the process that built it; a caller in any
//! other process gets a fresh pool, and the inherited one is leaked, never dropped
//! (its drop would signal threads, and possibly lock mutexes, that a worker held at
//! the moment of the fork). A pid check (one `getpid` per parallel section) needs no
//! `pthread_atfork` hook and so no `unsafe` and no libc; it also covers a child
//! forked while a parallel section was running.
//!
//! Nothing here touches rayon's global pool: a forked child that used it would hang.

use std::sync::{Arc, Mutex, OnceLock};

use crate::error::{Error, Result};

/// A rayon pool rebuilt on first use in each process.
#[derive(Debug)]
pub struct ForkSafePool {
    num_threads: usize,
    name: &'static str,
    slot: Mutex<Option<(u32, Arc<rayon::ThreadPool>)>>,
}

impl ForkSafePool {
    /// A pool of `num_threads` workers named `{name}-{i}`, started lazily.
    pub fn new(name: &'static str, num_threads: usize) -> Result<Self> {
        if num_threads == 0 {
            return Err(Error::value("num_threads", "must be >= 1, got 0"));
        }
        Ok(Self {
            num_threads,
            name,
            slot: Mutex::new(None),
        })
    }

    pub fn num_threads(&self) -> usize {
        self.num_threads
    }

    /// This process's pool, built (or rebuilt after a fork) if needed.
    pub fn get(&self) -> Result<Arc<rayon::ThreadPool>> {
        let pid = std::process::id();
        // A panic inside a job never holds this lock, so a poisoned one is still sound.
        let mut slot = self.slot.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((owner, pool)) = slot.as_ref() {
            if *owner == pid {
                return Ok(Arc::clone(pool));
            }
        }
        if let Some(inherited) = slot.take() {
            std::mem::forget(inherited);
        }
        let name = self.name;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(self.num_threads)
            .thread_name(move |i| format!("{name}-{i}"))
            .build()
            .map(Arc::new)
            .map_err(|e| {
                Error::config("num_threads", format!("cannot start worker threads: {e}"))
            })?;
        *slot = Some((pid, Arc::clone(&pool)));
        Ok(pool)
    }

    /// Runs `op` on a worker of this process's pool; where no pool can be started
    /// (threads exhausted), runs it on the calling thread, which gives the same
    /// results since nothing in safenav depends on the thread count.
    pub fn install<R: Send>(&self, op: impl FnOnce() -> R + Send) -> R {
        match self.get() {
            Ok(pool) => pool.install(op),
            Err(_) => op(),
        }
    }
}

/// Threads for the shared pool: `SAFENAV_NUM_THREADS` when it is a whole number >= 1,
/// else all cores.
pub fn default_num_threads() -> usize {
    std::env::var("SAFENAV_NUM_THREADS")
        .ok()
        .and_then(|text| text.trim().parse::<usize>().ok())
        .filter(|n| *n >= 1)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// The pool shared by pillarisation and the simulator.
pub fn shared() -> &'static ForkSafePool {
    static SHARED: OnceLock<ForkSafePool> = OnceLock::new();
    SHARED.get_or_init(|| ForkSafePool {
        num_threads: default_num_threads(),
        name: "safenav",
        slot: Mutex::new(None),
    })
}

/// Runs `op` where its parallel iterators should run: on the current pool when the
/// caller is already on a rayon worker (a caller's own `ThreadPool::install`, as the
/// thread-count tests do), else on the shared fork-safe pool. Library code calls
/// this around every `par_iter` instead of letting it reach rayon's global pool.
pub fn run<R: Send>(op: impl FnOnce() -> R + Send) -> R {
    if rayon::current_thread_index().is_some() {
        op()
    } else {
        shared().install(op)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    #[test]
    fn pools_run_work_and_keep_one_pool_per_process() {
        let pool = ForkSafePool::new("test", 2).unwrap();
        let a = pool.get().unwrap();
        let b = pool.get().unwrap();
        assert!(Arc::ptr_eq(&a, &b), "one process, one pool");
        let sum: u64 = pool.install(|| (0..1000u64).into_par_iter().sum());
        assert_eq!(sum, 499_500);
        assert_eq!(run(rayon::current_num_threads), shared().num_threads());
        assert!(ForkSafePool::new("test", 0).is_err());
    }

    /// A pool inherited from another process is replaced, not reused: simulated by
    /// planting a pool under a pid that is not ours.
    #[test]
    fn a_pool_from_another_process_is_replaced() {
        let pool = ForkSafePool::new("test", 1).unwrap();
        let planted = Arc::new(
            rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()
                .unwrap(),
        );
        *pool.slot.lock().unwrap() = Some((std::process::id().wrapping_add(1), planted.clone()));
        let fresh = pool.get().unwrap();
        assert!(!Arc::ptr_eq(&fresh, &planted));
        assert_eq!(pool.install(|| 2 + 2), 4);
    }
}

//! The compute pool: tile computations run here, off the async runtime, one worker thread
//! per device slot, fed from a bounded priority queue (interactive tile requests before
//! background jobs, FIFO within a priority). A full queue is refused at once, so the HTTP
//! layer can answer 503 with Retry-After instead of piling up work.

use std::collections::BinaryHeap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};

use thiserror::Error;
use tokio::sync::oneshot;

/// What a worker computes on. The network matcher adds one `Cuda` worker per GPU.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Device {
    Cpu { worker: usize },
    Cuda { ordinal: usize },
}

impl std::fmt::Display for Device {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Device::Cpu { worker } => write!(f, "cpu:{worker}"),
            Device::Cuda { ordinal } => write!(f, "cuda:{ordinal}"),
        }
    }
}

/// Interactive requests are served before background work.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Priority {
    Background = 0,
    Interactive = 1,
}

#[derive(Debug, Clone, Error, PartialEq, Eq)]
pub enum ComputeError {
    #[error("the compute queue is full ({capacity} tasks waiting)")]
    QueueFull { capacity: usize },
    #[error("the compute pool is shutting down")]
    ShuttingDown,
    #[error("a computation panicked: {0}")]
    Panicked(String),
}

type Task = Box<dyn FnOnce(&Device) + Send>;

struct Queued {
    priority: Priority,
    seq: u64,
    task: Task,
}

impl PartialEq for Queued {
    fn eq(&self, other: &Self) -> bool {
        (self.priority, self.seq) == (other.priority, other.seq)
    }
}
impl Eq for Queued {}
impl PartialOrd for Queued {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Queued {
    // Max-heap: higher priority first, then the lower sequence number (older) first.
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.priority
            .cmp(&other.priority)
            .then_with(|| other.seq.cmp(&self.seq))
    }
}

struct Shared {
    queue: Mutex<BinaryHeap<Queued>>,
    available: Condvar,
    capacity: usize,
    seq: AtomicU64,
    running: AtomicUsize,
    shutdown: AtomicBool,
}

/// A fixed set of device workers behind one bounded priority queue.
#[derive(Clone)]
pub struct ComputePool {
    shared: Arc<Shared>,
    devices: Arc<Vec<Device>>,
}

impl ComputePool {
    /// `cpu_workers` CPU workers (at least one) and a queue of `capacity` waiting tasks.
    pub fn new(cpu_workers: usize, capacity: usize) -> Self {
        let devices: Vec<Device> = (0..cpu_workers.max(1))
            .map(|worker| Device::Cpu { worker })
            .collect();
        Self::with_devices(devices, capacity)
    }

    /// The device pool for the layers served: one worker per GPU when a layer's matcher
    /// runs on CUDA (each worker pinned to its device: sources use that device's model
    /// replica), else `cpu_workers` CPU workers.
    pub fn for_devices(cpu_workers: usize, cuda_ordinals: &[usize], capacity: usize) -> Self {
        let mut ordinals = cuda_ordinals.to_vec();
        ordinals.sort_unstable();
        ordinals.dedup();
        if ordinals.is_empty() {
            return Self::new(cpu_workers, capacity);
        }
        let devices = ordinals
            .into_iter()
            .map(|ordinal| Device::Cuda { ordinal })
            .collect();
        Self::with_devices(devices, capacity)
    }

    pub fn with_devices(devices: Vec<Device>, capacity: usize) -> Self {
        let shared = Arc::new(Shared {
            queue: Mutex::new(BinaryHeap::new()),
            available: Condvar::new(),
            capacity: capacity.max(1),
            seq: AtomicU64::new(0),
            running: AtomicUsize::new(0),
            shutdown: AtomicBool::new(false),
        });
        for device in &devices {
            let shared = shared.clone();
            let name = format!("dsmtiles-{device}");
            let device = device.clone();
            let spawned = std::thread::Builder::new()
                .name(name.clone())
                .spawn(move || worker_loop(&shared, &device));
            if let Err(e) = spawned {
                tracing::error!("cannot start compute worker {name}: {e}");
            }
        }
        Self {
            shared,
            devices: Arc::new(devices),
        }
    }

    pub fn devices(&self) -> &[Device] {
        &self.devices
    }

    /// Tasks waiting (not yet running).
    pub fn queued(&self) -> usize {
        self.shared.queue.lock().map(|q| q.len()).unwrap_or(0)
    }

    /// Tasks running now.
    pub fn running(&self) -> usize {
        self.shared.running.load(Ordering::Relaxed)
    }

    pub fn capacity(&self) -> usize {
        self.shared.capacity
    }

    /// Queues `f`; refused at once when the queue is full. Await the result.
    pub async fn run<T, F>(&self, priority: Priority, f: F) -> Result<T, ComputeError>
    where
        T: Send + 'static,
        F: FnOnce(&Device) -> T + Send + 'static,
    {
        let (tx, rx) = oneshot::channel();
        let task: Task = Box::new(move |device: &Device| {
            let result = catch_unwind(AssertUnwindSafe(|| f(device))).map_err(|panic| {
                let message = panic
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "unknown panic".into());
                ComputeError::Panicked(message)
            });
            let _ = tx.send(result);
        });
        self.push(priority, task)?;
        rx.await.map_err(|_| ComputeError::ShuttingDown)?
    }

    fn push(&self, priority: Priority, task: Task) -> Result<(), ComputeError> {
        if self.shared.shutdown.load(Ordering::Relaxed) {
            return Err(ComputeError::ShuttingDown);
        }
        let mut queue = self
            .shared
            .queue
            .lock()
            .map_err(|_| ComputeError::ShuttingDown)?;
        if queue.len() >= self.shared.capacity {
            return Err(ComputeError::QueueFull {
                capacity: self.shared.capacity,
            });
        }
        let seq = self.shared.seq.fetch_add(1, Ordering::Relaxed);
        queue.push(Queued {
            priority,
            seq,
            task,
        });
        drop(queue);
        self.shared.available.notify_one();
        Ok(())
    }

    /// Stops the workers once the queue is drained of what is running.
    pub fn shutdown(&self) {
        self.shared.shutdown.store(true, Ordering::Relaxed);
        self.shared.available.notify_all();
    }
}

fn worker_loop(shared: &Shared, device: &Device) {
    loop {
        let task = {
            let Ok(mut queue) = shared.queue.lock() else {
                return;
            };
            loop {
                if shared.shutdown.load(Ordering::Relaxed) {
                    return;
                }
                if let Some(task) = queue.pop() {
                    break task;
                }
                queue = match shared.available.wait(queue) {
                    Ok(q) => q,
                    Err(_) => return,
                };
            }
        };
        shared.running.fetch_add(1, Ordering::Relaxed);
        (task.task)(device);
        shared.running.fetch_sub(1, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Occupies a one-worker pool until the returned sender sends, so that the next tasks
    /// queue up behind it.
    async fn block_the_worker(
        pool: &ComputePool,
    ) -> (
        std::sync::mpsc::Sender<()>,
        tokio::task::JoinHandle<Result<(), ComputeError>>,
    ) {
        let (release_tx, release_rx) = std::sync::mpsc::channel::<()>();
        let blocker = tokio::spawn({
            let pool = pool.clone();
            async move {
                pool.run(Priority::Interactive, move |_| {
                    let _ = release_rx.recv();
                })
                .await
            }
        });
        while pool.running() == 0 {
            tokio::task::yield_now().await;
        }
        (release_tx, blocker)
    }

    #[tokio::test]
    async fn interactive_tasks_overtake_background_ones() {
        let pool = ComputePool::new(1, 16);
        let order = Arc::new(Mutex::new(Vec::new()));
        let (release_tx, blocker) = block_the_worker(&pool).await;
        let mut handles = Vec::new();
        for (i, p) in [
            Priority::Background,
            Priority::Background,
            Priority::Interactive,
        ]
        .into_iter()
        .enumerate()
        {
            let order = order.clone();
            let pool = pool.clone();
            handles.push(tokio::spawn(async move {
                pool.run(p, move |_| order.lock().unwrap().push(i)).await
            }));
        }
        while pool.queued() < 3 {
            tokio::task::yield_now().await;
        }
        release_tx.send(()).unwrap();
        blocker.await.unwrap().unwrap();
        for h in handles {
            h.await.unwrap().unwrap();
        }
        assert_eq!(*order.lock().unwrap(), vec![2, 0, 1]);
    }

    #[tokio::test]
    async fn gpu_layers_get_one_worker_per_device_each_seeing_its_own() {
        let pool = ComputePool::for_devices(4, &[1, 0, 1], 8);
        assert_eq!(
            pool.devices(),
            [Device::Cuda { ordinal: 0 }, Device::Cuda { ordinal: 1 }]
        );
        // Block both workers at once: each task reports the device it runs on.
        let barrier = Arc::new(std::sync::Barrier::new(2));
        let run = |barrier: Arc<std::sync::Barrier>| {
            let pool = pool.clone();
            tokio::spawn(async move {
                pool.run(Priority::Interactive, move |d| {
                    barrier.wait();
                    d.clone()
                })
                .await
            })
        };
        let (a, b) = (run(barrier.clone()), run(barrier));
        let mut seen = vec![a.await.unwrap().unwrap(), b.await.unwrap().unwrap()];
        seen.sort_by_key(|d| d.to_string());
        assert_eq!(seen, pool.devices());
        let cpu = ComputePool::for_devices(3, &[], 8);
        assert_eq!(cpu.devices().len(), 3);
        assert!(matches!(cpu.devices()[2], Device::Cpu { worker: 2 }));
    }

    #[tokio::test]
    async fn full_queue_is_refused_and_panics_are_errors() {
        let pool = ComputePool::new(1, 1);
        let (release_tx, blocker) = block_the_worker(&pool).await;
        let queued = tokio::spawn({
            let pool = pool.clone();
            async move { pool.run(Priority::Interactive, |_| 1).await }
        });
        while pool.queued() < 1 {
            tokio::task::yield_now().await;
        }
        let refused = pool.run(Priority::Interactive, |_| 2).await;
        assert_eq!(refused, Err(ComputeError::QueueFull { capacity: 1 }));
        release_tx.send(()).unwrap();
        blocker.await.unwrap().unwrap();
        assert_eq!(queued.await.unwrap(), Ok(1));
        let panicked = pool
            .run(Priority::Interactive, |_| -> i32 { panic!("boom") })
            .await;
        assert!(matches!(panicked, Err(ComputeError::Panicked(m)) if m == "boom"));
    }
}

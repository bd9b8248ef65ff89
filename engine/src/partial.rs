//! Outputs being written, registered so that an interrupted process (Ctrl-C, SIGTERM) can
//! remove them before it exits: the binary's signal handler empties [`REGISTRY`].
//! Normal completion and errors are handled by their owners (staging directories removed
//! on drop); the registration only covers the exit that runs no destructors.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// A file or a whole directory tree.
    Tree,
    /// A directory this run created, removed only if empty (nothing else is touched).
    EmptyDir,
}

/// The paths registered; one global [`REGISTRY`] serves the process.
#[derive(Debug)]
pub struct Registry {
    entries: Mutex<Vec<(u64, PathBuf, Kind)>>,
    next_id: AtomicU64,
}

/// The process's registry, which the interrupt handler empties.
pub static REGISTRY: Registry = Registry::new();

/// While it lives, its path is removed if the process is interrupted.
#[derive(Debug)]
pub struct RemoveOnInterrupt {
    registry: &'static Registry,
    id: u64,
}

impl Registry {
    pub const fn new() -> Self {
        Self {
            entries: Mutex::new(Vec::new()),
            next_id: AtomicU64::new(0),
        }
    }

    fn register(&'static self, path: &Path, kind: Kind) -> RemoveOnInterrupt {
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        if let Ok(mut entries) = self.entries.lock() {
            entries.push((id, path.to_path_buf(), kind));
        }
        RemoveOnInterrupt { registry: self, id }
    }

    /// Removes everything registered (trees first, then the directories that held them)
    /// and forgets it; the paths removed. For the interrupt handler only.
    pub fn remove_registered(&self) -> Vec<PathBuf> {
        let entries = match self.entries.lock() {
            Ok(mut entries) => std::mem::take(&mut *entries),
            Err(_) => return Vec::new(),
        };
        let mut removed = Vec::new();
        for (_, path, _) in entries.iter().rev().filter(|e| e.2 == Kind::Tree) {
            // A writer still running may add a file between the listing and the rmdir.
            for _ in 0..3 {
                let result = if path.is_dir() {
                    std::fs::remove_dir_all(path)
                } else {
                    std::fs::remove_file(path)
                };
                if result.is_ok() || !path.exists() {
                    removed.push(path.clone());
                    break;
                }
            }
        }
        for (_, path, _) in entries.iter().rev().filter(|e| e.2 == Kind::EmptyDir) {
            if std::fs::remove_dir(path).is_ok() {
                removed.push(path.clone());
            }
        }
        removed
    }
}

impl Default for Registry {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for RemoveOnInterrupt {
    fn drop(&mut self) {
        if let Ok(mut entries) = self.registry.entries.lock() {
            entries.retain(|(id, _, _)| *id != self.id);
        }
    }
}

/// A partial file or directory tree: removed whole on an interrupt.
pub fn remove_on_interrupt(path: &Path) -> RemoveOnInterrupt {
    REGISTRY.register(path, Kind::Tree)
}

/// A directory this run created: removed on an interrupt if nothing else is left in it.
pub fn remove_if_empty_on_interrupt(path: &Path) -> RemoveOnInterrupt {
    REGISTRY.register(path, Kind::EmptyDir)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn registered_paths_are_removed_and_dropped_guards_forgotten() {
        let dir = tempfile::tempdir().unwrap();
        let created = dir.path().join("created");
        let tree = created.join("staging");
        std::fs::create_dir_all(tree.join("deep")).unwrap();
        std::fs::write(tree.join("deep/a.tif"), b"partial").unwrap();
        let kept = dir.path().join("kept.tif");
        std::fs::write(&kept, b"done").unwrap();
        // A registry of the test's own: the global one belongs to the process.
        static LOCAL: Registry = Registry::new();
        let _created = LOCAL.register(&created, Kind::EmptyDir);
        let _tree = LOCAL.register(&tree, Kind::Tree);
        drop(LOCAL.register(&kept, Kind::Tree));
        let removed = LOCAL.remove_registered();
        assert!(!tree.exists() && !created.exists(), "{removed:?}");
        assert!(kept.exists(), "a dropped guard no longer removes");
        assert!(LOCAL.remove_registered().is_empty());
    }
}

//! Live groups, their owners and leases.
//!
//! A group belongs to the client id that created it. It is freed by `close`, when the owner's
//! liveliness token disappears, or, for owners that never showed a token, after `lease` without
//! a request on it.

use std::collections::{HashMap, HashSet};
use std::hash::BuildHasher;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use protocol::{ErrorCode, ErrorReply};

use super::group::Group;

/// A live group and its bookkeeping (outside the group's lock, so the reaper never waits on a
/// step in progress).
pub struct Entry {
    /// Creator.
    pub owner: String,
    /// Envs it holds.
    pub envs: usize,
    /// Milliseconds since server start of the last request.
    last_used_ms: AtomicU64,
    /// The group.
    pub group: Mutex<Group>,
}

/// All groups of a server.
pub struct Registry {
    start: Instant,
    next_id: AtomicU64,
    ids: std::collections::hash_map::RandomState,
    max_envs_total: usize,
    lease: Duration,
    inner: Mutex<Inner>,
}

#[derive(Default)]
struct Inner {
    groups: HashMap<u64, Arc<Entry>>,
    envs: usize,
    live_clients: HashSet<String>,
}

impl Registry {
    /// An empty registry.
    pub fn new(max_envs_total: usize, lease: Duration) -> Registry {
        Registry {
            start: Instant::now(),
            next_id: AtomicU64::new(1),
            ids: std::collections::hash_map::RandomState::new(),
            max_envs_total,
            lease,
            inner: Mutex::new(Inner::default()),
        }
    }

    fn now_ms(&self) -> u64 {
        self.start.elapsed().as_millis() as u64
    }

    /// Reserves room for `envs` more envs (released again by [`Registry::release`]).
    pub fn reserve(&self, envs: usize) -> Result<(), ErrorReply> {
        let mut inner = self.inner.lock().expect("registry lock");
        if inner.envs + envs > self.max_envs_total {
            return Err(ErrorReply::new(
                ErrorCode::LimitExceeded,
                format!(
                    "the server holds {} of at most {} envs; {envs} more do not fit",
                    inner.envs, self.max_envs_total
                ),
            ));
        }
        inner.envs += envs;
        Ok(())
    }

    /// Returns reserved room.
    pub fn release(&self, envs: usize) {
        let mut inner = self.inner.lock().expect("registry lock");
        inner.envs -= envs;
    }

    /// Adds a group whose envs were reserved; returns its id.
    ///
    /// Ids are unguessable (SipHash under OS-random keys of a counter): an id is the capability
    /// to use a group, so no client can step or close another's by counting.
    pub fn insert(&self, owner: &str, group: Group) -> u64 {
        let n = self.next_id.fetch_add(1, Ordering::Relaxed);
        let mut inner = self.inner.lock().expect("registry lock");
        let mut id = self.ids.hash_one(n) >> 11; // 53 bits: exact as a double in any client language
        while id == 0 || inner.groups.contains_key(&id) {
            id = self.ids.hash_one(id) >> 11;
        }
        let entry = Arc::new(Entry {
            owner: owner.to_owned(),
            envs: group.len(),
            last_used_ms: AtomicU64::new(self.now_ms()),
            group: Mutex::new(group),
        });
        inner.groups.insert(id, entry);
        id
    }

    /// The group `id` (and marks it used).
    pub fn get(&self, id: u64) -> Result<Arc<Entry>, ErrorReply> {
        let inner = self.inner.lock().expect("registry lock");
        let entry = inner.groups.get(&id).cloned().ok_or_else(|| unknown(id))?;
        entry.last_used_ms.store(self.now_ms(), Ordering::Relaxed);
        Ok(entry)
    }

    /// Removes group `id`; its memory goes when the last request using it finishes.
    pub fn remove(&self, id: u64) -> Result<Arc<Entry>, ErrorReply> {
        let mut inner = self.inner.lock().expect("registry lock");
        let entry = inner.groups.remove(&id).ok_or_else(|| unknown(id))?;
        inner.envs -= entry.envs;
        Ok(entry)
    }

    /// Number of groups and of envs.
    pub fn counts(&self) -> (usize, usize) {
        let inner = self.inner.lock().expect("registry lock");
        (inner.groups.len(), inner.envs)
    }

    /// A client's liveliness token appeared.
    pub fn client_alive(&self, client: &str) {
        self.inner
            .lock()
            .expect("registry lock")
            .live_clients
            .insert(client.to_owned());
    }

    /// A client's liveliness token went away: frees its groups; returns their ids.
    pub fn client_gone(&self, client: &str) -> Vec<u64> {
        let mut inner = self.inner.lock().expect("registry lock");
        inner.live_clients.remove(client);
        let ids: Vec<u64> = inner
            .groups
            .iter()
            .filter(|(_, e)| e.owner == client)
            .map(|(&id, _)| id)
            .collect();
        for id in &ids {
            let e = inner.groups.remove(id).expect("listed above");
            inner.envs -= e.envs;
        }
        ids
    }

    /// Frees groups idle for longer than the lease whose owner shows no liveliness token;
    /// returns `(id, owner)` of each.
    pub fn reap(&self) -> Vec<(u64, String)> {
        let now = self.now_ms();
        let lease = self.lease.as_millis() as u64;
        let mut inner = self.inner.lock().expect("registry lock");
        let expired: Vec<(u64, String)> = inner
            .groups
            .iter()
            .filter(|(_, e)| {
                !inner.live_clients.contains(&e.owner)
                    && now.saturating_sub(e.last_used_ms.load(Ordering::Relaxed)) > lease
            })
            .map(|(&id, e)| (id, e.owner.clone()))
            .collect();
        for (id, _) in &expired {
            let e = inner.groups.remove(id).expect("listed above");
            inner.envs -= e.envs;
        }
        expired
    }
}

fn unknown(id: u64) -> ErrorReply {
    ErrorReply::new(
        ErrorCode::UnknownGroup,
        format!("no group {id} (never created, closed, or freed by its lease)"),
    )
}

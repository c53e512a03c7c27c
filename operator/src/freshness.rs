//! When a watch cache may stand in for a read from the API server.
//!
//! The operator reads an MpcController, its pods and its ControllerRevisions from watch
//! caches, which lag the API server by the time a watch event takes to arrive. A lag is
//! harmless except for one thing: the operator must never act on a view older than its own
//! last write (a pod it just created missing, one it just deleted still running, a status
//! it just recorded not there yet). So every write remembers what it left behind (the
//! object's resource version, or that it is gone), and a cached copy is used only when it
//! shows at least that much; otherwise the object is read fresh, as before. This is the
//! "expectations" of Kubernetes' own ReplicaSet controller, keyed by object and by version.
//!
//! Resource versions are compared as the integers the API server gives (comparable since
//! Kubernetes 1.35's KEP-5504); one that is not an integer counts as not current.

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// What this operator's last write left of one object.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Written {
    /// The object exists at this resource version or later (a create, a patch, a graceful
    /// delete that set its deletion timestamp).
    At(String),
    /// The object is gone.
    Gone,
}

/// Whether a cached copy's resource version (`None`: not in the cache) shows the write.
pub fn shows(written: &Written, cached: Option<&str>) -> bool {
    match (written, cached) {
        (Written::Gone, None) => true,
        // Gone, and in the cache: the cache lags (or the name was made again; a fresh read
        // says which).
        (Written::Gone, Some(_)) => false,
        (Written::At(_), None) => false,
        (Written::At(want), Some(have)) => at_least(have, want),
    }
}

/// Whether resource version `have` is `want` or later.
pub fn at_least(have: &str, want: &str) -> bool {
    if have == want {
        return true;
    }
    match (have.parse::<u64>(), want.parse::<u64>()) {
        (Ok(h), Ok(w)) => h >= w,
        _ => false,
    }
}

/// The kinds of object whose writes are remembered.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Kind {
    MpcController,
    Pod,
    ControllerRevision,
}

/// The writes not yet seen in the caches, by the MpcController that made them and by
/// object. An entry the cache never shows (somebody else deleted the pod right after this
/// operator patched it, say) expires after [`Expectations::TTL`], so a stuck entry costs
/// fresh reads for a while, never a wrong decision.
#[derive(Debug, Default)]
pub struct Expectations {
    pending: Mutex<BTreeMap<Key, (Written, Instant)>>,
}

/// Kind, namespace, the MpcController whose reconcile wrote, the object's name.
type Key = (Kind, String, String, String);

impl Expectations {
    pub const TTL: Duration = Duration::from_secs(60);

    /// Remembers a write of `name` in `namespace` by `owner`'s reconcile.
    pub fn wrote(&self, kind: Kind, namespace: &str, owner: &str, name: &str, written: Written) {
        let mut pending = self.pending.lock().unwrap_or_else(|e| e.into_inner());
        let key = (kind, namespace.to_owned(), owner.to_owned(), name.to_owned());
        pending.insert(key, (written, Instant::now()));
    }

    /// Remembers a write whose answer is the object itself.
    pub fn wrote_object<K: kube::Resource>(&self, kind: Kind, owner: &str, obj: &K) {
        let meta = obj.meta();
        if let (Some(ns), Some(name), Some(rv)) = (&meta.namespace, &meta.name, &meta.resource_version) {
            self.wrote(kind, ns, owner, name, Written::At(rv.clone()));
        }
    }

    /// Whether the cache shows every remembered write of `kind` by `owner`'s reconciles in
    /// `namespace`; `version_of` gives an object's cached resource version by name (`None`:
    /// not cached). Writes the cache shows, and expired ones, are forgotten.
    pub fn cache_shows(
        &self,
        kind: Kind,
        namespace: &str,
        owner: &str,
        version_of: impl Fn(&str) -> Option<String>,
    ) -> bool {
        let mut pending = self.pending.lock().unwrap_or_else(|e| e.into_inner());
        let mut current = true;
        pending.retain(|(k, ns, o, name), (written, at)| {
            if *k != kind || ns != namespace || o != owner {
                return true;
            }
            if at.elapsed() > Self::TTL || shows(written, version_of(name).as_deref()) {
                return false;
            }
            current = false;
            true
        });
        current
    }

    /// Forgets every write by `owner`'s reconciles (the MpcController is gone).
    pub fn forget(&self, namespace: &str, owner: &str) {
        let mut pending = self.pending.lock().unwrap_or_else(|e| e.into_inner());
        pending.retain(|(_, ns, o, _), _| ns != namespace || o != owner);
    }

    /// How many writes wait to be seen.
    pub fn len(&self) -> usize {
        self.pending.lock().unwrap_or_else(|e| e.into_inner()).len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_later_or_equal_version_shows_a_write_and_an_earlier_one_does_not() {
        assert!(shows(&Written::At("120".into()), Some("120")));
        assert!(shows(&Written::At("120".into()), Some("121")));
        assert!(!shows(&Written::At("120".into()), Some("119")));
        assert!(!shows(&Written::At("120".into()), None));
        // Versions compare as integers, not as text.
        assert!(shows(&Written::At("99".into()), Some("100")));
        assert!(!shows(&Written::At("100".into()), Some("99")));
    }

    #[test]
    fn a_deleted_object_is_shown_only_by_its_absence() {
        assert!(shows(&Written::Gone, None));
        assert!(!shows(&Written::Gone, Some("500")));
    }

    #[test]
    fn a_version_that_is_no_integer_is_current_only_when_equal() {
        assert!(at_least("abc", "abc"));
        assert!(!at_least("abd", "abc"));
        assert!(!at_least("12", "x"));
    }

    #[test]
    fn the_cache_is_current_once_it_shows_every_write_of_that_controller() {
        let e = Expectations::default();
        e.wrote(Kind::Pod, "ns", "a", "a-mpc-1", Written::At("10".into()));
        e.wrote(Kind::Pod, "ns", "a", "a-mpc-2", Written::Gone);
        e.wrote(Kind::Pod, "ns", "b", "b-mpc-1", Written::At("50".into()));
        // The cache has a-mpc-1 at 9 (behind) and a-mpc-2 still there.
        let lagging = |n: &str| match n {
            "a-mpc-1" => Some("9".to_owned()),
            "a-mpc-2" => Some("8".to_owned()),
            _ => None,
        };
        assert!(!e.cache_shows(Kind::Pod, "ns", "a", lagging));
        assert_eq!(e.len(), 3);
        // a-mpc-1 caught up, a-mpc-2 still there: still not current, one write forgotten.
        let half = |n: &str| match n {
            "a-mpc-1" => Some("11".to_owned()),
            "a-mpc-2" => Some("8".to_owned()),
            _ => None,
        };
        assert!(!e.cache_shows(Kind::Pod, "ns", "a", half));
        assert_eq!(e.len(), 2);
        let caught_up = |n: &str| (n == "a-mpc-1").then(|| "11".to_owned());
        assert!(e.cache_shows(Kind::Pod, "ns", "a", caught_up));
        // b's write is b's: untouched by a's reads; another kind or namespace has none.
        assert_eq!(e.len(), 1);
        assert!(e.cache_shows(Kind::ControllerRevision, "ns", "b", |_| None));
        assert!(e.cache_shows(Kind::Pod, "other", "b", |_| None));
        assert!(!e.cache_shows(Kind::Pod, "ns", "b", |_| None));
        e.forget("ns", "b");
        assert!(e.is_empty());
    }
}

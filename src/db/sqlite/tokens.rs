//! The rows of tokens recently presented, so that a request need not read
//! its token from the database.
//!
//! This cache is correct because the adapter is the only writer of its
//! file ([`super::lock`]): every revocation goes through
//! [`super::SqliteStore::revoke_token`], which forgets the token once the
//! revocation is stored (or was tried), and the next request reads the row
//! afresh. A request that read a row before a revocation cannot put it
//! back: a row read is kept only if no revocation happened since before it
//! was read (the `epoch`). On a database other processes write
//! (PostgreSQL) no such cache is kept: every request reads its token.

use std::collections::HashMap;
use std::sync::Mutex;

use crate::db::cells::TokenRecord;

/// Most token rows kept.
pub const TOKEN_CACHE: usize = 4096;

#[derive(Debug, Default)]
pub(super) struct TokenCache {
    inner: Mutex<Inner>,
}

#[derive(Debug, Default)]
struct Inner {
    /// Revocations so far.
    epoch: u64,
    rows: HashMap<String, TokenRecord>,
}

impl TokenCache {
    /// A cached row, or the epoch to give [`TokenCache::keep`] with the row
    /// read from the database.
    pub(super) fn get(&self, id: &str) -> Result<TokenRecord, u64> {
        let inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        inner.rows.get(id).cloned().ok_or(inner.epoch)
    }

    /// Keeps a row read after [`TokenCache::get`] answered `epoch`, unless
    /// it is revoked or a revocation happened since.
    pub(super) fn keep(&self, epoch: u64, row: &TokenRecord) {
        let mut inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        if inner.epoch != epoch || row.revoked_at.is_some() {
            return;
        }
        if inner.rows.len() >= TOKEN_CACHE {
            inner.rows.clear();
        }
        inner.rows.insert(row.id.clone(), row.clone());
    }

    /// Drops a token's row (after its revocation was stored, or tried).
    pub(super) fn forget(&self, id: &str) {
        let mut inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        inner.epoch += 1;
        inner.rows.remove(id);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(id: &str, revoked: bool) -> TokenRecord {
        TokenRecord {
            id: id.into(),
            cell_id: "cel_a".into(),
            scope: "write".into(),
            label: None,
            hash: "00".into(),
            created_at: 0,
            created_by: None,
            revoked_at: revoked.then_some(1),
        }
    }

    #[test]
    fn a_row_read_before_a_revocation_is_not_kept() {
        let cache = TokenCache::default();
        // Read, then kept: the next request finds it.
        let epoch = cache.get("tok_1").unwrap_err();
        cache.keep(epoch, &row("tok_1", false));
        assert_eq!(cache.get("tok_1").unwrap().id, "tok_1");
        // Revoked: forgotten at once.
        cache.forget("tok_1");
        assert!(cache.get("tok_1").is_err());
        // A request read the row before the revocation was stored and
        // keeps it after: refused, the next request reads it afresh.
        let before = cache.get("tok_2").unwrap_err();
        cache.forget("tok_2");
        cache.keep(before, &row("tok_2", false));
        assert!(cache.get("tok_2").is_err());
        // A revoked row is never kept.
        let epoch = cache.get("tok_3").unwrap_err();
        cache.keep(epoch, &row("tok_3", true));
        assert!(cache.get("tok_3").is_err());
    }
}

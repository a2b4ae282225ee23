//! Cell tokens and the admin token: making them, and the [`Caller`] a
//! presented token stands for.
//!
//! Cell tokens look like `rcl_<id>_<secret>`: the id part finds the stored
//! row, and the SHA-256 of the whole token is compared with the stored hash
//! in constant time. The admin token is compared the same way with its
//! hash, computed once at start-up; neither is ever stored.

use std::collections::HashMap;

use rand::RngCore;
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

use super::caller::{Caller, Scope};
use super::{App, Error, Result};

/// Prefix of cell tokens.
pub const TOKEN_PREFIX: &str = "rcl_";

/// The token check's configuration: the admin token's hash, if any, and
/// the cache of cell tokens' rows.
#[derive(Clone, Default)]
pub struct Tokens {
    admin_hash: Option<[u8; 32]>,
    tokens: std::sync::Arc<TokenCache>,
}

/// Most token rows `TokenCache` keeps.
pub const TOKEN_CACHE: usize = 4096;

/// The stored rows of tokens recently presented, so that a request need
/// not read its token from the database. Revocation goes through
/// [`TokenCache::forget`], which the revoke handler calls once the
/// revocation is stored: the next request reads the row afresh. A request
/// that read a row before a revocation cannot put it back: a row read is
/// kept only if no revocation happened since before it was read (the
/// `epoch`). Tokens are revoked through the API only (recal is the only
/// writer of its database).
#[derive(Default)]
struct TokenCache {
    inner: std::sync::Mutex<TokenCacheInner>,
}

#[derive(Default)]
struct TokenCacheInner {
    /// Revocations so far.
    epoch: u64,
    rows: HashMap<String, crate::db::cells::TokenRecord>,
}

impl TokenCache {
    /// A cached row, or the epoch to give [`TokenCache::keep`] with the row
    /// read from the database.
    fn get(&self, id: &str) -> std::result::Result<crate::db::cells::TokenRecord, u64> {
        let inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        inner.rows.get(id).cloned().ok_or(inner.epoch)
    }

    /// Keeps a row read after [`TokenCache::get`] answered `epoch`, unless
    /// it is revoked or a revocation happened since.
    fn keep(&self, epoch: u64, row: &crate::db::cells::TokenRecord) {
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
    fn forget(&self, id: &str) {
        let mut inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        inner.epoch += 1;
        inner.rows.remove(id);
    }
}

impl std::fmt::Debug for Tokens {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tokens")
            .field("enabled", &self.admin_hash.is_some())
            .finish()
    }
}

fn sha256(s: &str) -> [u8; 32] {
    Sha256::digest(s.as_bytes()).into()
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

impl Tokens {
    /// Forgets what is cached of a token, once its revocation is stored
    /// (or was tried): the next request that presents it reads its row.
    pub fn forget_token(&self, id: &str) {
        self.tokens.forget(id);
    }

    /// The check with this admin token, or open mode without one.
    pub fn new(admin_token: Option<&str>) -> Tokens {
        Tokens {
            admin_hash: admin_token.map(sha256),
            tokens: std::sync::Arc::default(),
        }
    }

    /// Whether tokens are required.
    pub fn enabled(&self) -> bool {
        self.admin_hash.is_some()
    }

    /// Whether `token` is the admin token (compared by hash, in constant
    /// time).
    pub fn is_admin_token(&self, token: &str) -> bool {
        match &self.admin_hash {
            Some(h) => bool::from(sha256(token).ct_eq(h)),
            None => false,
        }
    }
}

/// A new cell token: its id (`tok_…`), the secret shown once, and the hash
/// to store.
pub struct NewToken {
    pub id: String,
    pub secret: String,
    pub hash: String,
}

/// Makes a cell token from the operating system's random source (128 bits
/// of id, 256 bits of secret).
pub fn new_token() -> NewToken {
    let mut id = [0u8; 16];
    let mut secret = [0u8; 32];
    rand::rngs::OsRng.fill_bytes(&mut id);
    rand::rngs::OsRng.fill_bytes(&mut secret);
    let id_part = hex(&id);
    let token = format!("{TOKEN_PREFIX}{id_part}_{}", hex(&secret));
    NewToken {
        id: format!("tok_{id_part}"),
        hash: hash_token(&token),
        secret: token,
    }
}

/// Hex SHA-256 of a token, as stored.
pub fn hash_token(token: &str) -> String {
    hex(&sha256(token))
}

/// The token id a cell token names, if it has the cell-token shape.
fn token_id_of(token: &str) -> Option<String> {
    let rest = token.strip_prefix(TOKEN_PREFIX)?;
    let (id, secret) = rest.split_once('_')?;
    let ok = id.len() == 32
        && secret.len() == 64
        && id
            .bytes()
            .chain(secret.bytes())
            .all(|b| b.is_ascii_hexdigit());
    ok.then(|| format!("tok_{id}"))
}

/// The caller a token stands for.
pub async fn caller_of(app: &App, token: &str) -> Result<Caller> {
    if app.tokens.is_admin_token(token) {
        return Ok(Caller::admin());
    }
    let invalid = || Error::Unauthorized {
        reason: "the token is not valid (unknown or revoked)".into(),
        invalid_token: true,
    };
    let id = token_id_of(token).ok_or_else(invalid)?;
    let rec = match app.tokens.tokens.get(&id) {
        Ok(rec) => rec,
        Err(epoch) => {
            let rec = app.db.token(&id).await?.ok_or_else(invalid)?;
            app.tokens.tokens.keep(epoch, &rec);
            rec
        }
    };
    let presented = hash_token(token);
    let same: bool = presented.as_bytes().ct_eq(rec.hash.as_bytes()).into();
    if !same || rec.revoked_at.is_some() {
        return Err(invalid());
    }
    let scope = Scope::parse(&rec.scope)
        .ok_or_else(|| Error::Internal(format!("stored token scope {:?}", rec.scope)))?;
    Ok(Caller {
        cell: Some(rec.cell_id),
        scope,
        token_id: Some(rec.id),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(id: &str, revoked: bool) -> crate::db::cells::TokenRecord {
        crate::db::cells::TokenRecord {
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

    #[test]
    fn tokens_have_their_shape_and_hash() {
        let t = new_token();
        assert!(t.secret.starts_with(TOKEN_PREFIX));
        assert_eq!(token_id_of(&t.secret).as_deref(), Some(t.id.as_str()));
        assert_eq!(t.hash, hash_token(&t.secret));
        assert_eq!(t.hash.len(), 64);
        assert!(!t.hash.contains(&t.secret[4..]));
        let u = new_token();
        assert_ne!(t.secret, u.secret);
        assert_ne!(t.id, u.id);
        assert_eq!(token_id_of("rcl_short_x"), None);
        assert_eq!(token_id_of("Bearer"), None);
    }

    #[test]
    fn admin_token_compares_by_hash() {
        let auth = Tokens::new(Some("0123456789abcdef-admin"));
        assert!(auth.enabled());
        assert!(auth.is_admin_token("0123456789abcdef-admin"));
        assert!(!auth.is_admin_token("0123456789abcdef-admiN"));
        assert!(!Tokens::new(None).is_admin_token(""));
    }
}

//! Cell tokens and the admin token: making them, and the [`Caller`] a
//! presented token stands for.
//!
//! Cell tokens look like `rcl_<id>_<secret>`: the id part finds the stored
//! row, and the SHA-256 of the whole token is compared with the stored hash
//! in constant time. The admin token is compared the same way with its
//! hash, computed once at start-up; neither is ever stored.

use rand::RngCore;
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

use super::caller::{Caller, Scope};
use super::{App, Error, Result};

/// Prefix of cell tokens.
pub const TOKEN_PREFIX: &str = "rcl_";

/// The token check's configuration: the admin token's hash, if any.
/// Cell tokens' rows are the database's to answer
/// ([`crate::db::Db::token`]): it never answers a row older than a
/// revocation answered before the call, on any instance (the SQLite
/// adapter, the only writer of its file, keeps a cache its revocations
/// clear; PostgreSQL's reads the row on every request), so nothing here
/// caches a row another instance could have revoked.
#[derive(Clone, Default)]
pub struct Tokens {
    admin_hash: Option<[u8; 32]>,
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
    /// The check with this admin token, or open mode without one.
    pub fn new(admin_token: Option<&str>) -> Tokens {
        Tokens {
            admin_hash: admin_token.map(sha256),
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
    let rec = app.db.token(&id).await?.ok_or_else(invalid)?;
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

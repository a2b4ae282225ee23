//! Who is calling, and what they may see (API.md "Cells and tokens"): the
//! [`Caller`] a request's token stands for, made by the token check
//! ([`super::tokens`]) and given to every use case that reads or writes a
//! cell's data.

/// Token id recorded as `created_by` for writes made with the admin token.
pub const ADMIN_TOKEN_ID: &str = "admin";

/// What a caller may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scope {
    /// Read its cell's data (and run pure computations).
    Read,
    /// Read and write its cell's data.
    Write,
    /// Everything, every cell (the admin token, or open mode).
    Admin,
}

impl Scope {
    /// `read` / `write` as stored for cell tokens.
    pub fn parse(s: &str) -> Option<Scope> {
        match s {
            "read" => Some(Scope::Read),
            "write" => Some(Scope::Write),
            _ => None,
        }
    }
}

/// The authenticated caller of a request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller {
    /// The caller's cell (`None` for the admin).
    pub cell: Option<String>,
    pub scope: Scope,
    /// Id of the token used (`admin` for the admin token; `None` in open
    /// mode), recorded as `created_by` on every stored write.
    pub token_id: Option<String>,
}

impl Caller {
    /// The caller when no admin token is configured.
    pub fn open() -> Caller {
        Caller {
            cell: None,
            scope: Scope::Admin,
            token_id: None,
        }
    }

    /// The admin token's caller.
    pub fn admin() -> Caller {
        Caller {
            cell: None,
            scope: Scope::Admin,
            token_id: Some(ADMIN_TOKEN_ID.to_string()),
        }
    }

    pub fn is_admin(&self) -> bool {
        self.scope == Scope::Admin
    }

    /// Whether data owned by `owner` (`None`: the admin's) is visible.
    pub fn sees(&self, owner: Option<&str>) -> bool {
        self.is_admin() || (owner.is_some() && owner == self.cell.as_deref())
    }

    /// The cell lists are cut to: `None` (all) for the admin.
    pub fn list_filter(&self) -> Option<&str> {
        if self.is_admin() {
            None
        } else {
            self.cell.as_deref()
        }
    }

    /// The token id to record on a write.
    pub fn created_by(&self) -> Option<String> {
        self.token_id.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn visibility() {
        let a = Caller {
            cell: Some("cel_a".into()),
            scope: Scope::Write,
            token_id: Some("tok_1".into()),
        };
        assert!(a.sees(Some("cel_a")));
        assert!(!a.sees(Some("cel_b")));
        assert!(!a.sees(None));
        assert_eq!(a.list_filter(), Some("cel_a"));
        assert!(Caller::admin().sees(Some("cel_b")));
        assert!(Caller::admin().sees(None));
        assert_eq!(Caller::admin().list_filter(), None);
    }
}

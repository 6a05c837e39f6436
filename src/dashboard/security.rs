//! What a write to the dashboard must show (issue 27, item 4): the token
//! printed at start-up, and, when the browser names the page it comes
//! from, this dashboard's own origin. Reading needs neither. Pure.

/// The header that carries the token (or the form field `token`).
pub const TOKEN_HEADER: &str = "x-tcu-token";

/// Why a write was refused.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Refused {
    #[error(
        "no token: writes need the token the daemon printed at start-up (header x-tcu-token or form field token)"
    )]
    NoToken,
    #[error("wrong token")]
    WrongToken,
    #[error(
        "origin {origin:?} is not this dashboard ({host:?}): a page of another site cannot write"
    )]
    CrossOrigin { origin: String, host: String },
}

/// Equal, in a time that does not depend on where they differ.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// A write's check: the token (`given`) equals `expected`, and an `Origin`
/// header, when there is one (browsers send it with every POST; scripts
/// need not), is `http://` + the `Host` the request was sent to.
pub fn check_write(
    expected: &str,
    given: Option<&str>,
    origin: Option<&str>,
    host: Option<&str>,
) -> Result<(), Refused> {
    if let Some(origin) = origin {
        let host = host.unwrap_or("");
        let ok = origin
            .strip_prefix("http://")
            .is_some_and(|o| !host.is_empty() && o.eq_ignore_ascii_case(host));
        if !ok {
            return Err(Refused::CrossOrigin {
                origin: origin.to_string(),
                host: host.to_string(),
            });
        }
    }
    match given {
        None | Some("") => Err(Refused::NoToken),
        Some(t) if same(t.as_bytes(), expected.as_bytes()) => Ok(()),
        Some(_) => Err(Refused::WrongToken),
    }
}

/// A token of 128 random bits, in hex.
#[must_use]
pub fn token_from(random: [u8; 16]) -> String {
    use std::fmt::Write as _;
    random.iter().fold(String::with_capacity(32), |mut s, b| {
        let _ = write!(s, "{b:02x}");
        s
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: &str = "00112233445566778899aabbccddeeff";

    #[test]
    fn a_write_needs_the_token() {
        assert_eq!(check_write(T, Some(T), None, None), Ok(()));
        assert_eq!(check_write(T, None, None, None), Err(Refused::NoToken));
        assert_eq!(check_write(T, Some(""), None, None), Err(Refused::NoToken));
        assert_eq!(
            check_write(T, Some("00112233445566778899aabbccddeef0"), None, None),
            Err(Refused::WrongToken)
        );
        assert_eq!(
            check_write(T, Some("0011"), None, None),
            Err(Refused::WrongToken)
        );
    }

    #[test]
    fn another_sites_page_cannot_write_even_with_the_token() {
        let host = Some("127.0.0.1:8080");
        assert_eq!(
            check_write(T, Some(T), Some("http://127.0.0.1:8080"), host),
            Ok(())
        );
        for origin in [
            "http://evil.example",
            "https://127.0.0.1:8080",
            "null",
            "http://127.0.0.1:8081",
        ] {
            assert!(
                matches!(
                    check_write(T, Some(T), Some(origin), host),
                    Err(Refused::CrossOrigin { .. })
                ),
                "{origin}"
            );
        }
        assert!(matches!(
            check_write(T, Some(T), Some("http://127.0.0.1:8080"), None),
            Err(Refused::CrossOrigin { .. })
        ));
    }

    #[test]
    fn the_token_is_the_random_bytes_in_hex() {
        assert_eq!(token_from([0xAB; 16]).len(), 32);
        assert_eq!(&token_from([0xAB; 16])[..4], "abab");
    }
}

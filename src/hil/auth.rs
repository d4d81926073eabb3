//! Authentication of the HIL link (docs/hil-protocol.md, "Authentication"): the pre-shared key and
//! its file, the keys derived from it for the handshake and for each session, and the tag every
//! datagram ends with.
//!
//! Every datagram, in both directions, ends with a 16-byte tag: HMAC-SHA-256 over all the bytes
//! before it, truncated to its first 16 bytes. The handshake's datagrams (Hello, and the Refused
//! answering one) are keyed from the pre-shared key alone; every other datagram with keys
//! derived from the pre-shared key, both sides' fresh nonces and the session id, one per
//! direction. So no datagram of an earlier session verifies in a later one, a replayed Hello can
//! never be confirmed, and a datagram reflected back at its sender does not verify either.
//!
//! `Auth::Insecure` (a simulated robot started with `--insecure`) keeps the format and replaces the
//! HMAC with a CRC-32: damage is detected, nothing is authenticated.

use hmac::{Hmac, KeyInit, Mac};
use sha2::{Digest, Sha256};
use std::fmt;
use std::io::Write;
use std::path::Path;

/// Tag length (bytes): HMAC-SHA-256 truncated to 128 bits.
pub const TAG_LEN: usize = 16;
/// Pre-shared key length (bytes).
pub const KEY_LEN: usize = 32;
/// Nonce length (bytes) of each side of the handshake.
pub const NONCE_LEN: usize = 16;

pub type Nonce = [u8; NONCE_LEN];

/// What went wrong with a key or its file, worded with what to do.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct KeyError(pub String);

/// The pre-shared key of a driver and its clients. Its `Debug` shows a fingerprint, never the key.
#[derive(Clone, PartialEq, Eq)]
pub struct Psk([u8; KEY_LEN]);

impl fmt::Debug for Psk {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Psk(fingerprint {})", self.fingerprint())
    }
}

impl Psk {
    pub fn from_bytes(b: [u8; KEY_LEN]) -> Psk {
        Psk(b)
    }

    /// A fresh key from the operating system's random source.
    pub fn generate() -> Result<Psk, KeyError> {
        let mut b = [0u8; KEY_LEN];
        getrandom::fill(&mut b)
            .map_err(|e| KeyError(format!("no random numbers from the system: {e}")))?;
        Ok(Psk(b))
    }

    /// Eight hex digits that tell keys apart without revealing them (both ends print it, so that
    /// an operator can see they hold the same key).
    pub fn fingerprint(&self) -> String {
        let mut h = Sha256::new();
        h.update(b"FJHL2 fingerprint");
        h.update(self.0);
        hex(&h.finalize()[..4])
    }

    /// The key file's text: 64 hex digits and a newline.
    pub fn to_file_text(&self) -> String {
        format!("{}\n", hex(&self.0))
    }

    pub fn parse(text: &str) -> Result<Psk, KeyError> {
        let t = text.trim();
        if t.len() != 2 * KEY_LEN || !t.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(KeyError(format!(
                "a key file holds {} hex digits (a {KEY_LEN}-byte key), found {} characters; \
                 make one with `flexjoint keygen PATH`",
                2 * KEY_LEN,
                t.len()
            )));
        }
        let mut b = [0u8; KEY_LEN];
        for (i, byte) in b.iter_mut().enumerate() {
            *byte = u8::from_str_radix(&t[2 * i..2 * i + 2], 16).expect("checked hex digits");
        }
        Ok(Psk(b))
    }

    /// Reads a key file, refusing one that anyone but its owner may read or write.
    pub fn from_file(path: &Path) -> Result<Psk, KeyError> {
        use std::os::unix::fs::PermissionsExt;
        let shown = path.display();
        let meta = std::fs::metadata(path).map_err(|e| {
            KeyError(format!(
                "key file {shown}: {e}; make one with `flexjoint keygen {shown}`"
            ))
        })?;
        if !meta.is_file() {
            return Err(KeyError(format!("key file {shown} is not a regular file")));
        }
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(KeyError(format!(
                "key file {shown} has mode {mode:03o}: group or others may read it, and anyone \
                 who reads it can drive the robot; run `chmod 600 {shown}`"
            )));
        }
        let text = std::fs::read_to_string(path)
            .map_err(|e| KeyError(format!("key file {shown}: {e}")))?;
        Psk::parse(&text).map_err(|e| KeyError(format!("key file {shown}: {e}")))
    }

    /// Writes a new key file with mode 0600; never replaces an existing file.
    pub fn write_new(&self, path: &Path) -> Result<(), KeyError> {
        use std::os::unix::fs::OpenOptionsExt;
        let shown = path.display();
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(path)
            .map_err(|e| {
                if e.kind() == std::io::ErrorKind::AlreadyExists {
                    KeyError(format!(
                        "{shown} exists; keygen never replaces a key (a driver or client may use \
                         it): remove it first, or choose another path"
                    ))
                } else {
                    KeyError(format!("cannot create {shown}: {e}"))
                }
            })?;
        f.write_all(self.to_file_text().as_bytes())
            .and_then(|_| f.sync_all())
            .map_err(|e| KeyError(format!("cannot write {shown}: {e}")))
    }
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// How a driver or a client authenticates its datagrams.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Auth {
    /// HMAC-SHA-256 with keys derived from this pre-shared key.
    Key(Psk),
    /// A CRC-32 in place of the tag: no authentication, for a simulated robot on a trusted host.
    Insecure,
}

impl Auth {
    /// A fresh random key (what an in-process driver and its client share).
    pub fn generate() -> Result<Auth, KeyError> {
        Psk::generate().map(Auth::Key)
    }

    pub fn is_secure(&self) -> bool {
        matches!(self, Auth::Key(_))
    }

    /// What the start-up lines say: the key's fingerprint, or that there is none.
    pub fn describe(&self) -> String {
        match self {
            Auth::Key(k) => format!("HMAC-SHA-256, key fingerprint {}", k.fingerprint()),
            Auth::Insecure => "NONE (--insecure: anyone who can reach the port can drive the \
                               robot)"
                .into(),
        }
    }

    /// The keys of the handshake: Hello, and the Refused that answers one.
    pub fn hello_keys(&self) -> KeyPair {
        self.derive(b"FJHL2 hello", &[])
    }

    /// The keys of one session, bound to both nonces and the session id.
    pub fn session_keys(&self, client: &Nonce, driver: &Nonce, session: u32) -> KeyPair {
        let mut ctx = [0u8; 2 * NONCE_LEN + 4];
        ctx[..NONCE_LEN].copy_from_slice(client);
        ctx[NONCE_LEN..2 * NONCE_LEN].copy_from_slice(driver);
        ctx[2 * NONCE_LEN..].copy_from_slice(&session.to_le_bytes());
        self.derive(b"FJHL2 session", &ctx)
    }

    fn derive(&self, label: &[u8], ctx: &[u8]) -> KeyPair {
        match self {
            Auth::Insecure => KeyPair {
                c2d: MacKey::Crc,
                d2c: MacKey::Crc,
            },
            Auth::Key(psk) => {
                let one = |dir: &[u8]| {
                    let mut m = HmacSha256::new_from_slice(&psk.0).expect("HMAC takes any key");
                    m.update(label);
                    m.update(dir);
                    m.update(ctx);
                    let k = m.finalize().into_bytes();
                    MacKey::Hmac(Box::new(
                        HmacSha256::new_from_slice(&k).expect("HMAC takes any key"),
                    ))
                };
                KeyPair {
                    c2d: one(b" c2d"),
                    d2c: one(b" d2c"),
                }
            }
        }
    }
}

type HmacSha256 = Hmac<Sha256>;

/// The key of one direction: an HMAC state with the key's pads already absorbed (cloned per
/// datagram, so a tag costs the message's blocks only), or the CRC of an insecure link.
#[derive(Clone)]
pub enum MacKey {
    Hmac(Box<HmacSha256>),
    Crc,
}

impl fmt::Debug for MacKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            MacKey::Hmac(_) => "MacKey::Hmac(…)",
            MacKey::Crc => "MacKey::Crc",
        })
    }
}

impl MacKey {
    /// The tag of `data`.
    pub fn tag(&self, data: &[u8]) -> [u8; TAG_LEN] {
        let mut out = [0u8; TAG_LEN];
        match self {
            MacKey::Hmac(m) => {
                let mut m = (**m).clone();
                m.update(data);
                out.copy_from_slice(&m.finalize().into_bytes()[..TAG_LEN]);
            }
            MacKey::Crc => out[..4].copy_from_slice(&crc32fast::hash(data).to_le_bytes()),
        }
        out
    }

    /// Whether `tag` is the tag of `data`, compared in constant time.
    pub fn verify(&self, data: &[u8], tag: &[u8]) -> bool {
        match self {
            MacKey::Hmac(m) => {
                let mut m = (**m).clone();
                m.update(data);
                m.verify_truncated_left(tag).is_ok()
            }
            MacKey::Crc => {
                tag.len() == TAG_LEN
                    && tag[..4] == crc32fast::hash(data).to_le_bytes()
                    && tag[4..].iter().all(|b| *b == 0)
            }
        }
    }
}

/// The keys of both directions.
#[derive(Debug, Clone)]
pub struct KeyPair {
    /// Client → driver.
    pub c2d: MacKey,
    /// Driver → client.
    pub d2c: MacKey,
}

/// A fresh nonce.
pub fn nonce() -> Result<Nonce, KeyError> {
    let mut n = [0u8; NONCE_LEN];
    getrandom::fill(&mut n)
        .map_err(|e| KeyError(format!("no random numbers from the system: {e}")))?;
    Ok(n)
}

/// A fresh nonzero session id.
pub fn session_id() -> Result<u32, KeyError> {
    loop {
        let id = getrandom::u32()
            .map_err(|e| KeyError(format!("no random numbers from the system: {e}")))?;
        if id != 0 {
            return Ok(id);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hmac_sha256_matches_rfc4231_case_2() {
        // RFC 4231, test case 2: key "Jefe", data "what do ya want for nothing?".
        let m = MacKey::Hmac(Box::new(HmacSha256::new_from_slice(b"Jefe").unwrap()));
        let t = m.tag(b"what do ya want for nothing?");
        assert_eq!(hex(&t), "5bdcc146bf60754e6a042426089575c7");
        assert!(m.verify(b"what do ya want for nothing?", &t));
        assert!(!m.verify(b"what do ya want for nothing!", &t));
    }

    #[test]
    fn keys_are_bound_to_direction_nonces_and_session() {
        let a = Auth::Key(Psk::from_bytes([7; KEY_LEN]));
        let k = a.session_keys(&[1; 16], &[2; 16], 5);
        let t = k.c2d.tag(b"x");
        assert!(k.c2d.verify(b"x", &t));
        assert!(
            !k.d2c.verify(b"x", &t),
            "a reflected datagram must not verify"
        );
        for other in [
            a.session_keys(&[1; 16], &[3; 16], 5),
            a.session_keys(&[0; 16], &[2; 16], 5),
            a.session_keys(&[1; 16], &[2; 16], 6),
            Auth::Key(Psk::from_bytes([8; KEY_LEN])).session_keys(&[1; 16], &[2; 16], 5),
        ] {
            assert!(!other.c2d.verify(b"x", &t));
        }
        assert!(!a.hello_keys().c2d.verify(b"x", &t));
    }

    #[test]
    fn key_files_round_trip_and_refuse_loose_permissions() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("fj-auth-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("k");
        let _ = std::fs::remove_file(&path);
        let k = Psk::generate().unwrap();
        k.write_new(&path).unwrap();
        assert_eq!(
            std::fs::metadata(&path).unwrap().permissions().mode() & 0o777,
            0o600
        );
        assert_eq!(Psk::from_file(&path).unwrap(), k);
        assert!(k.write_new(&path).unwrap_err().0.contains("exists"));
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o640)).unwrap();
        let e = Psk::from_file(&path).unwrap_err().0;
        assert!(e.contains("chmod 600"), "{e}");
        assert!(
            !format!("{k:?}").contains(&hex(&k.0)),
            "Debug shows the key"
        );
        assert!(Psk::parse("abc").is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}

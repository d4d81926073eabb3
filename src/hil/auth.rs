//! Authentication of the HIL link (docs/hil-protocol.md, "Authentication"): the pre-shared key and
//! its file, the keys derived from it for the handshake and for each session, and the tag every
//! datagram ends with.
//!
//! Every datagram, in both directions, ends with a 16-byte tag: HMAC-SHA-256 over all the bytes
//! before it, truncated to its first 16 bytes. The handshake's datagrams (Hello, and the Refused
//! answering one) are keyed from the pre-shared key alone; every other datagram with keys
//! derived from the pre-shared key, both sides' fresh nonces and the session id, one per
//! direction. So no datagram of an earlier session verifies in a later one, a datagram reflected
//! back at its sender does not verify either, and a replayed Hello, which does verify, is made
//! worthless by the driver's handshake cookies ([`CookieJar`]).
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

/// A handshake cookie's length (bytes).
pub const COOKIE_LEN: usize = 16;
/// A handshake cookie: what a driver's Challenge gives for one Hello nonce and address.
pub type Cookie = [u8; COOKIE_LEN];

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

    /// Parses a key file's text (docs/hil-protocol.md, "The key"): 64 hex digits in either case,
    /// with any whitespace before and after them (the newline `keygen` writes, a CRLF, a trailing
    /// space) and nothing else. Each refusal says what is wrong and where, since a key copied by
    /// hand goes wrong in ways a length alone does not tell apart.
    pub fn parse(text: &str) -> Result<Psk, KeyError> {
        Psk::parse_bytes(text.as_bytes())
    }

    /// [`Psk::parse`] on a file's raw bytes, so that a binary file is refused by what it holds.
    pub fn parse_bytes(raw: &[u8]) -> Result<Psk, KeyError> {
        const MAKE: &str = "make one with `flexjoint keygen PATH`";
        let want = 2 * KEY_LEN;
        let lead = raw.iter().take_while(|b| b.is_ascii_whitespace()).count();
        let body = raw[lead..].trim_ascii_end();
        if body.is_empty() {
            return Err(KeyError(format!(
                "the key file is empty; it holds {want} hex digits (a {KEY_LEN}-byte key): {MAKE}"
            )));
        }
        if body.len() >= 2 && body[0] == b'0' && (body[1] | 0x20) == b'x' {
            return Err(KeyError(format!(
                "the key starts with `{}`: write its {want} hex digits without a prefix",
                String::from_utf8_lossy(&body[..2])
            )));
        }
        // Positions count from 1 over the whole file, as an editor shows them.
        for (i, &b) in body.iter().enumerate() {
            let at = lead + i + 1;
            if b.is_ascii_hexdigit() {
                continue;
            }
            return Err(KeyError(if b.is_ascii_whitespace() {
                format!(
                    "whitespace at character {at}, inside the key: its {want} hex digits are \
                     one word with nothing between them"
                )
            } else if b.is_ascii_graphic() {
                format!(
                    "character {at} is `{}`, not a hex digit (0-9, a-f, A-F); a key is {want} \
                     hex digits: {MAKE}",
                    b as char
                )
            } else {
                format!(
                    "byte {at} is 0x{b:02x}, not a hex digit: a key file is text, {want} hex \
                     digits and a newline (is this the right file?); {MAKE}"
                )
            }));
        }
        if body.len() != want {
            return Err(KeyError(format!(
                "the key has {} hex digits; a key has {want} (a {KEY_LEN}-byte key): {MAKE}",
                body.len()
            )));
        }
        let mut b = [0u8; KEY_LEN];
        for (byte, pair) in b.iter_mut().zip(body.chunks_exact(2)) {
            let digit = |c: u8| (c as char).to_digit(16).unwrap_or(0) as u8;
            *byte = digit(pair[0]) << 4 | digit(pair[1]);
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
        let raw = std::fs::read(path).map_err(|e| KeyError(format!("key file {shown}: {e}")))?;
        Psk::parse_bytes(&raw).map_err(|e| KeyError(format!("key file {shown}: {e}")))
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

/// The driver's handshake cookies (docs/hil-protocol.md, "The handshake"), so that an authentic
/// Hello counts only when it is fresh. A captured Hello stays authentic forever, since it is keyed
/// from the pre-shared key alone; what makes it worthless is that the driver answers a Hello
/// without a valid cookie only with a Challenge (the same in every state), and takes up a Hello
/// only with the cookie it issued, for this nonce, to this address, in the last one or two
/// epochs, and only once. Making that second Hello takes the key. The cookie is stateless
/// (HMAC under a secret of this driver process), so that strangers cannot fill the driver's memory;
/// the few cookies redeemed are remembered until they lapse, and only key holders can redeem.
pub struct CookieJar {
    secret: Box<HmacSha256>,
    /// Nonces whose cookie was redeemed, with the epoch of the cookie: at most
    /// [`CookieJar::REMEMBERED`], the oldest forgotten first (a key holder flooding the driver
    /// with fresh Hellos can only make its own replays count).
    redeemed: std::collections::VecDeque<(Nonce, u64)>,
}

/// Whether a Hello's cookie lets it count.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Redeem {
    /// Issued for this nonce and address, not lapsed, not used before: the Hello counts.
    Fresh,
    /// Missing (zero), lapsed, for another nonce or address, or wrong: answer a Challenge.
    Invalid,
    /// Valid but redeemed already: a replay of a counted Hello, dropped.
    Replayed,
}

impl CookieJar {
    /// A cookie is valid in the epoch it was issued and the next: 5 to 10 s, longer than any
    /// handshake's round trip and short enough that a replay needs the same address at once.
    pub const EPOCH_NS: u64 = 5_000_000_000;
    const REMEMBERED: usize = 64;

    pub fn new() -> Result<CookieJar, KeyError> {
        let mut k = [0u8; KEY_LEN];
        getrandom::fill(&mut k)
            .map_err(|e| KeyError(format!("no random numbers from the system: {e}")))?;
        let secret = HmacSha256::new_from_slice(&k).expect("HMAC takes any key length");
        Ok(CookieJar {
            secret: Box::new(secret),
            redeemed: Default::default(),
        })
    }

    fn cookie(&self, from: &std::net::SocketAddr, nonce: &Nonce, epoch: u64) -> HmacSha256 {
        let mut m = (*self.secret).clone();
        m.update(b"FJHL3 cookie");
        match from.ip() {
            std::net::IpAddr::V4(a) => m.update(&a.to_ipv6_mapped().octets()),
            std::net::IpAddr::V6(a) => m.update(&a.octets()),
        }
        m.update(&from.port().to_le_bytes());
        m.update(nonce);
        m.update(&epoch.to_le_bytes());
        m
    }

    /// The cookie for a Hello with `nonce` from `from`, at monotonic time `now_ns`.
    pub fn issue(&self, from: &std::net::SocketAddr, nonce: &Nonce, now_ns: u64) -> Cookie {
        let mut out = [0u8; COOKIE_LEN];
        let tag = self.cookie(from, nonce, now_ns / Self::EPOCH_NS).finalize();
        out.copy_from_slice(&tag.into_bytes()[..COOKIE_LEN]);
        out
    }

    /// Checks a Hello's cookie, and remembers a fresh one as redeemed.
    pub fn redeem(
        &mut self,
        from: &std::net::SocketAddr,
        nonce: &Nonce,
        cookie: &Cookie,
        now_ns: u64,
    ) -> Redeem {
        let now = now_ns / Self::EPOCH_NS;
        let Some(epoch) = [now, now.saturating_sub(1)].into_iter().find(|e| {
            self.cookie(from, nonce, *e)
                .verify_truncated_left(cookie)
                .is_ok()
        }) else {
            return Redeem::Invalid;
        };
        self.redeemed.retain(|(_, e)| e + 1 >= now);
        if self.redeemed.iter().any(|(n, _)| n == nonce) {
            return Redeem::Replayed;
        }
        if self.redeemed.len() >= Self::REMEMBERED {
            self.redeemed.pop_front();
        }
        self.redeemed.push_back((*nonce, epoch));
        Redeem::Fresh
    }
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

    #[test]
    fn cookies_count_once_for_their_nonce_and_address_until_they_lapse() {
        let mut jar = CookieJar::new().unwrap();
        let here: std::net::SocketAddr = "10.0.0.2:4000".parse().unwrap();
        let there: std::net::SocketAddr = "10.0.0.3:4000".parse().unwrap();
        let other_port: std::net::SocketAddr = "10.0.0.2:4001".parse().unwrap();
        let (n, m) = ([1u8; NONCE_LEN], [2u8; NONCE_LEN]);
        let t0 = 7 * CookieJar::EPOCH_NS + 1;
        let c = jar.issue(&here, &n, t0);
        assert_eq!(jar.redeem(&here, &n, &[0; COOKIE_LEN], t0), Redeem::Invalid);
        assert_eq!(jar.redeem(&there, &n, &c, t0), Redeem::Invalid);
        assert_eq!(jar.redeem(&other_port, &n, &c, t0), Redeem::Invalid);
        assert_eq!(jar.redeem(&here, &m, &c, t0), Redeem::Invalid);
        let mut flipped = c;
        flipped[15] ^= 1;
        assert_eq!(jar.redeem(&here, &n, &flipped, t0), Redeem::Invalid);
        // Valid through the next epoch, once.
        let t1 = t0 + CookieJar::EPOCH_NS;
        assert_eq!(jar.redeem(&here, &n, &c, t1), Redeem::Fresh);
        assert_eq!(jar.redeem(&here, &n, &c, t1), Redeem::Replayed);
        // Lapsed two epochs on, even unused.
        let c2 = jar.issue(&here, &m, t0);
        assert_eq!(
            jar.redeem(&here, &m, &c2, t0 + 2 * CookieJar::EPOCH_NS),
            Redeem::Invalid
        );
        // Another driver process (another secret) issues other cookies.
        let mut other = CookieJar::new().unwrap();
        assert_eq!(other.redeem(&here, &n, &c, t0), Redeem::Invalid);
    }

    #[test]
    fn key_file_text_is_read_as_documented_and_each_refusal_says_where() {
        let k = Psk::from_bytes(core::array::from_fn(|i| (i * 37 + 11) as u8));
        let digits = hex(&k.0);
        // Accepted: either case, whitespace around the digits (keygen's newline, CRLF, tabs).
        for text in [
            digits.clone(),
            format!("{digits}\n"),
            format!("  {}\r\n", digits.to_uppercase()),
            format!("\t{digits} \n\n"),
        ] {
            assert_eq!(Psk::parse(&text).unwrap(), k, "{text:?}");
        }
        let refused = |raw: &[u8], words: &[&str]| {
            let e = Psk::parse_bytes(raw).unwrap_err().0;
            for w in words {
                assert!(e.contains(w), "{raw:?}: {e}");
            }
        };
        refused(b"", &["empty"]);
        refused(b" \n", &["empty"]);
        refused(
            format!("0x{}", &digits[2..]).as_bytes(),
            &["`0x`", "prefix"],
        );
        refused(format!("0X{digits}").as_bytes(), &["`0X`", "prefix"]);
        let mut spaced = digits.clone();
        spaced.insert(32, ' ');
        refused(spaced.as_bytes(), &["whitespace at character 33"]);
        let mut g = digits.clone().into_bytes();
        g[9] = b'g';
        refused(&g, &["character 10 is `g`", "not a hex digit"]);
        let mut bin = digits.clone().into_bytes();
        bin[0] = 0xff;
        refused(&bin, &["byte 1 is 0xff", "text"]);
        refused(&digits.as_bytes()[..62], &["has 62 hex digits", "64"]);
        refused(format!("{digits}00").as_bytes(), &["has 66 hex digits"]);
        refused(
            format!(" {}", &digits[..10]).as_bytes(),
            &["has 10 hex digits"],
        );
    }
}

//! The leaves of the file: each value checked where it is deserialized, so toml attaches
//! the value's span and serde_path_to_error the key path, and checked the same way when
//! it comes from the environment.

use super::*;

// The checks run inside visitors, not after `T::deserialize` returns: toml attaches the
// span of the value being deserialized to an error raised while it is being
// deserialized, and an array hands out no span of its own element otherwise (the error
// would point at the `[`).

/// A string checked by `parse`.
pub(super) struct StrVisitor<T>(fn(&str) -> Result<T, String>);

impl<T> de::Visitor<'_> for StrVisitor<T> {
    type Value = T;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a string")
    }

    fn visit_str<E: de::Error>(self, v: &str) -> Result<T, E> {
        (self.0)(v).map_err(E::custom)
    }
}

/// Accepts a string from the file through `parse`.
pub(super) fn from_string<'de, D, T>(
    d: D,
    parse: fn(&str) -> Result<T, String>,
) -> Result<T, D::Error>
where
    D: Deserializer<'de>,
{
    d.deserialize_str(StrVisitor(parse))
}

/// An integer checked by `check`.
pub(super) struct IntVisitor<T>(fn(i64) -> Result<T, String>);

impl<T> de::Visitor<'_> for IntVisitor<T> {
    type Value = T;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("an integer")
    }

    fn visit_i64<E: de::Error>(self, v: i64) -> Result<T, E> {
        (self.0)(v).map_err(E::custom)
    }

    fn visit_u64<E: de::Error>(self, v: u64) -> Result<T, E> {
        let v = i64::try_from(v).map_err(|_| E::custom(format!("too large, got {v}")))?;
        self.visit_i64(v)
    }
}

/// A number (a TOML integer or float) checked by `check`.
pub(super) struct FloatVisitor<T>(fn(f64) -> Result<T, String>);

impl<T> de::Visitor<'_> for FloatVisitor<T> {
    type Value = T;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a number")
    }

    fn visit_f64<E: de::Error>(self, v: f64) -> Result<T, E> {
        (self.0)(v).map_err(E::custom)
    }

    #[allow(clippy::cast_precision_loss)] // a limit beyond 2^53 is refused anyway
    fn visit_i64<E: de::Error>(self, v: i64) -> Result<T, E> {
        self.visit_f64(v as f64)
    }

    #[allow(clippy::cast_precision_loss)]
    fn visit_u64<E: de::Error>(self, v: u64) -> Result<T, E> {
        self.visit_f64(v as f64)
    }
}

pub(super) fn parse_listen(s: &str) -> Result<SocketAddr, String> {
    s.parse()
        .map_err(|_| format!("must be an IP address and a port like \"127.0.0.1:8080\", got {s:?}"))
}

pub(super) fn parse_db(s: &str) -> Result<PathBuf, String> {
    if s.is_empty() {
        Err("must not be empty".to_owned())
    } else {
        Ok(PathBuf::from(s))
    }
}

pub(super) fn parse_host(s: &str) -> Result<IpAddr, String> {
    s.parse().map_err(|_| {
        format!("must be an IP address like \"192.168.1.10\" (not a host name), got {s:?}")
    })
}

pub(super) fn parse_device(s: &str) -> Result<PathBuf, String> {
    let path = Path::new(s);
    if s.is_empty() {
        Err("must not be empty".to_owned())
    } else if !path.is_absolute() {
        Err(format!(
            "must be an absolute path like \"/dev/ttyUSB0\", got {s:?}"
        ))
    } else {
        Ok(path.to_owned())
    }
}

pub(super) fn parse_station_id(s: &str) -> Result<StationId, String> {
    StationId::parse(s).map_err(|e| e.to_string())
}

/// `scheme://host[:port]` as a browser serialises an origin.
pub(super) fn parse_origin(s: &str) -> Result<CorsOrigin, String> {
    if s == "*" {
        return Err(
            "\"*\" is not accepted: list the origins (the dashboard needs none)".to_owned(),
        );
    }
    let bad = |why: &str| format!("{s:?} is not an origin: {why}");
    let lower = s.to_ascii_lowercase();
    let (scheme, rest) = lower
        .split_once("://")
        .ok_or_else(|| bad("expected scheme://host[:port], e.g. \"https://example.com\""))?;
    let default_port = match scheme {
        "http" => 80,
        "https" => 443,
        _ => return Err(bad("the scheme must be http or https")),
    };
    // What follows the authority: a browser never sends a path, query or fragment.
    let (authority, tail) = match rest.find(['/', '?', '#']) {
        Some(i) => rest.split_at(i),
        None => (rest, ""),
    };
    let (host, port) = split_host_port(authority).ok_or_else(|| bad("bad host or port"))?;
    let host = match host.strip_prefix('[').and_then(|h| h.strip_suffix(']')) {
        // As a browser writes it: compressed, lowercase.
        Some(v6) => format!(
            "[{}]",
            v6.parse::<Ipv6Addr>()
                .map_err(|_| bad("bad IPv6 address"))?
        ),
        None if valid_host(host) => host.to_owned(),
        None => {
            return Err(bad(
                "the host must be letters, digits, '-' and '.' (punycode for other names), \
                 an IPv4 address, or an IPv6 address in brackets",
            ));
        }
    };
    let port = match port {
        None => None,
        Some(p) => {
            let n: u16 = p
                .parse()
                .ok()
                .filter(|&n| n != 0 && !p.starts_with('0'))
                .ok_or_else(|| bad("the port must be 1 to 65535"))?;
            (n != default_port).then_some(n)
        }
    };
    let canonical = match port {
        Some(p) => format!("{scheme}://{host}:{p}"),
        None => format!("{scheme}://{host}"),
    };
    if canonical != s || !tail.is_empty() {
        return Err(format!(
            "{s:?} is not an origin as a browser sends it (lowercase, no path, no default \
             port): write {canonical:?}"
        ));
    }
    Ok(CorsOrigin(canonical))
}

/// `host[:port]`, the host possibly a bracketed IPv6 address (brackets kept).
pub(super) fn split_host_port(authority: &str) -> Option<(&str, Option<&str>)> {
    if let Some(rest) = authority.strip_prefix('[') {
        let (v6, after) = rest.split_once(']')?;
        let host = authority.get(..v6.len() + 2)?;
        match after {
            "" => Some((host, None)),
            _ => Some((host, Some(after.strip_prefix(':')?))),
        }
    } else {
        match authority.split_once(':') {
            Some((host, port)) => Some((host, Some(port))),
            None => Some((authority, None)),
        }
    }
}

/// A DNS name of `[a-z0-9-]` labels (which includes dotted IPv4).
pub(super) fn valid_host(host: &str) -> bool {
    host.len() <= 253
        && host.split('.').all(|label| {
            !label.is_empty()
                && label.len() <= 63
                && !label.starts_with('-')
                && !label.ends_with('-')
                && label
                    .bytes()
                    .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-')
        })
}

/// A newtype over a checked string value, deserialized through its parser.
macro_rules! string_leaf {
    ($(#[$m:meta])* $name:ident($t:ty) = $parse:path) => {
        $(#[$m])*
        #[derive(Debug, Clone, PartialEq)]
        pub(super) struct $name(pub(super) $t);

        impl<'de> Deserialize<'de> for $name {
            fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                from_string(d, $parse).map(Self)
            }
        }
    };
}

string_leaf!(Listen(SocketAddr) = parse_listen);
string_leaf!(DbPath(PathBuf) = parse_db);
string_leaf!(ModelPath(PathBuf) = parse_db);
string_leaf!(CaPath(PathBuf) = parse_db);
string_leaf!(Host(IpAddr) = parse_host);
string_leaf!(DevicePath(PathBuf) = parse_device);
string_leaf!(IdField(StationId) = parse_station_id);
string_leaf!(OcppUrl(String) = parse_ocpp_url);
string_leaf!(ChargePointId(String) = parse_cp_id);
string_leaf!(IdTagField(String) = parse_id_tag);
string_leaf!(Password(String) = parse_password);

pub(super) fn parse_ocpp_url(s: &str) -> Result<String, String> {
    network::parse_url(s).map_err(|e| e.to_string())
}

fn parse_cp_id(s: &str) -> Result<String, String> {
    network::parse_charge_point_id(s).map_err(|e| e.to_string())
}

fn parse_id_tag(s: &str) -> Result<String, String> {
    if network::id_tag_ok(s) {
        Ok(s.to_owned())
    } else {
        Err(format!(
            "must be 1 to {} printable characters (an OCPP id tag), got {s:?}",
            network::MAX_ID_TAG_CHARS
        ))
    }
}

pub(super) fn parse_password(s: &str) -> Result<String, String> {
    // OCPP 1.6 security: a basic-auth password of 16 to 40 bytes; anything printable here.
    if s.is_empty() || s.len() > 256 || s.chars().any(char::is_control) {
        Err("must be 1 to 256 bytes, no control characters".to_owned())
    } else {
        Ok(s.to_owned())
    }
}

impl<'de> Deserialize<'de> for CorsOrigin {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        from_string(d, parse_origin)
    }
}

/// An integer from the environment (surrounding blanks allowed).
pub(super) fn parse_int(s: &str) -> Result<i64, String> {
    s.trim()
        .parse()
        .map_err(|_| format!("must be an integer, got {s:?}"))
}

/// A newtype over an integer in a range.
macro_rules! int_leaf {
    ($(#[$m:meta])* $name:ident($t:ty) in $lo:literal ..= $hi:literal) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        pub(super) struct $name(pub(super) $t);

        impl $name {
            pub(super) fn new(v: i64) -> Result<Self, String> {
                if ($lo..=$hi).contains(&v) {
                    if let Ok(x) = <$t>::try_from(v) {
                        return Ok(Self(x));
                    }
                }
                Err(format!("must be {} to {}, got {v}", $lo, $hi))
            }
        }

        impl<'de> Deserialize<'de> for $name {
            fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                d.deserialize_i64(IntVisitor(Self::new))
            }
        }
    };
}

int_leaf!(Port(u16) in 1..=65535);
int_leaf!(
    /// A Modbus unit id: 1 to 247 address a device (0 is broadcast, above 247 reserved).
    UnitId(u8) in 1..=247
);
int_leaf!(QueueCapacity(usize) in 1..=64);
int_leaf!(
    /// 256 MiB: the API's bodies are JSON and calibration CSVs.
    BodyLimit(usize) in 1..=268_435_456
);
int_leaf!(TimeoutSecs(u64) in 1..=3600);
int_leaf!(BatchIntervalMs(u64) in 1..=60_000);
int_leaf!(ChannelCapacity(usize) in 1..=1_048_576);
int_leaf!(
    /// Each retry costs up to a phase's time budget; more than a few only keeps a car waiting.
    Retries(u32) in 0..=5
);

/// A newtype over a positive, finite float at most `MAX`.
macro_rules! limit_leaf {
    ($name:ident, $max:expr, $why:literal) => {
        #[derive(Debug, Clone, Copy, PartialEq)]
        pub(super) struct $name(pub(super) f64);

        impl $name {
            pub(super) fn new(v: f64) -> Result<Self, String> {
                if !(v.is_finite() && v > 0.0) {
                    Err(format!("must be positive and finite, got {v}"))
                } else if v > $max {
                    Err(format!(
                        concat!("must be at most {} (", $why, "), got {}"),
                        $max, v
                    ))
                } else {
                    Ok(Self(v))
                }
            }
        }

        impl<'de> Deserialize<'de> for $name {
            fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                d.deserialize_f64(FloatVisitor(Self::new))
            }
        }
    };
}

limit_leaf!(
    ForceLimit,
    FT150_FORCE_RANGE_N,
    "the FT-150's rated range: above it the reading saturates and the limit could never trip"
);
limit_leaf!(
    TorqueLimit,
    FT150_TORQUE_RANGE_NM,
    "the FT-150's rated range: above it the reading saturates and the limit could never trip"
);
limit_leaf!(MoveTimeout, 600.0, "10 minutes; the value is in seconds");
limit_leaf!(ChargeLimit, 86_400.0, "24 hours; the value is in seconds");

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(super) enum Controller {
    Cb3,
    ESeries,
}

impl From<Controller> for ControllerKind {
    fn from(c: Controller) -> Self {
        match c {
            Controller::Cb3 => Self::Cb3,
            Controller::ESeries => Self::ESeries,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(super) enum Transport {
    Serial,
    Urcap,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(super) enum SimFt {
    Serial,
    Urcap,
    Both,
}

impl From<SimFt> for FtTransport {
    fn from(f: SimFt) -> Self {
        match f {
            SimFt::Serial => Self::Serial,
            SimFt::Urcap => Self::Tcp,
            SimFt::Both => Self::Both,
        }
    }
}

//! Options of the OSC profiles.

use std::fmt;
use std::str::FromStr;

use super::names::{NameCase, ShapeNames};
use crate::error::{Error, Result};

/// Default largest datagram: a 1500-byte Ethernet MTU minus IPv4 (20) and UDP (8) headers, so
/// packets are never fragmented on a LAN.
pub const DEFAULT_MAX_DATAGRAM: usize = 1472;
/// The receive buffer of Unity's OscJack and OscCore (they drop anything larger).
pub const OSCJACK_MAX_DATAGRAM: usize = 4096;
/// Smallest accepted datagram limit (the IPv4 minimum reassembly size).
pub const MIN_DATAGRAM: usize = 576;
/// Largest accepted datagram limit: the largest IPv4 UDP payload.
pub const MAX_DATAGRAM_LIMIT: usize = 65_507;
/// Character name used in the default namespace `/facecast/default`.
pub const DEFAULT_CHARACTER: &str = "default";

/// The namespace `/facecast/<character>` for a character name.
pub fn namespace_for(character: &str) -> String {
    format!("/facecast/{character}")
}

/// Which OSC profile.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Profile {
    /// facecast's own FLAME stream (every group of the layout).
    Flame,
    /// ARKit-52 weights.
    Arkit,
    /// The VMC protocol.
    Vmc,
}

impl Profile {
    /// The profile's name (`flame`, `arkit`, `vmc`).
    pub fn name(self) -> &'static str {
        match self {
            Profile::Flame => "flame",
            Profile::Arkit => "arkit",
            Profile::Vmc => "vmc",
        }
    }
}

impl fmt::Display for Profile {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Profile {
    type Err = Error;
    fn from_str(s: &str) -> Result<Profile> {
        match s {
            "flame" => Ok(Profile::Flame),
            "arkit" => Ok(Profile::Arkit),
            "vmc" => Ok(Profile::Vmc),
            other => Err(Error::Config(format!(
                "unknown profile `{other}` (expected flame, arkit or vmc)"
            ))),
        }
    }
}

/// Options of the `flame` profile.
#[derive(Clone, Debug, PartialEq)]
pub struct FlameOptions {
    /// Address prefix of every message, e.g. `/facecast/default`.
    pub namespace: String,
}

/// How the `arkit` profile sends the 52 weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ArkitMode {
    /// One message `<ns>/arkit` with 52 floats in canonical order.
    Array,
    /// One message `<ns>/arkit/<name>` with one float per shape.
    PerShape,
}

/// Options of the `arkit` profile.
#[derive(Clone, Debug, PartialEq)]
pub struct ArkitOptions {
    /// Address prefix of every message.
    pub namespace: String,
    /// One message or one per shape.
    pub mode: ArkitMode,
    /// Shape names in per-shape mode (camelCase by default).
    pub names: ShapeNames,
}

/// Options of the `vmc` profile.
#[derive(Clone, Debug, PartialEq)]
pub struct VmcOptions {
    /// Blendshape clip names (PascalCase Perfect Sync names by default).
    pub names: ShapeNames,
    /// Local position sent with the `Neck` bone, Unity frame, metres.
    pub neck_position: [f32; 3],
    /// Local position sent with the `Head` bone, Unity frame, metres.
    pub head_position: [f32; 3],
}

impl Default for VmcOptions {
    fn default() -> VmcOptions {
        VmcOptions {
            names: ShapeNames::new(NameCase::Pascal),
            neck_position: super::vmc::DEFAULT_NECK_POSITION,
            head_position: super::vmc::DEFAULT_HEAD_POSITION,
        }
    }
}

/// A profile with its options.
#[derive(Clone, Debug, PartialEq)]
pub enum ProfileOptions {
    /// `flame`.
    Flame(FlameOptions),
    /// `arkit`.
    Arkit(ArkitOptions),
    /// `vmc`.
    Vmc(VmcOptions),
}

impl ProfileOptions {
    /// Which profile.
    pub fn profile(&self) -> Profile {
        match self {
            ProfileOptions::Flame(_) => Profile::Flame,
            ProfileOptions::Arkit(_) => Profile::Arkit,
            ProfileOptions::Vmc(_) => Profile::Vmc,
        }
    }

    /// The default options of `profile` for the default character.
    pub fn default_for(profile: Profile) -> ProfileOptions {
        let namespace = namespace_for(DEFAULT_CHARACTER);
        match profile {
            Profile::Flame => ProfileOptions::Flame(FlameOptions { namespace }),
            Profile::Arkit => ProfileOptions::Arkit(ArkitOptions {
                namespace,
                mode: ArkitMode::Array,
                names: ShapeNames::new(NameCase::Camel),
            }),
            Profile::Vmc => ProfileOptions::Vmc(VmcOptions::default()),
        }
    }
}

/// Bundles or bare messages.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Packing {
    /// Time-tagged bundles (split to fit the datagram limit, same tag on every part).
    Bundled,
    /// One message per datagram, no time tags (for receivers that mishandle bundles).
    Unbundled,
}

/// Everything an [`super::Encoder`] needs.
#[derive(Clone, Debug, PartialEq)]
pub struct OscConfig {
    /// Profile and its options.
    pub profile: ProfileOptions,
    /// Largest datagram to produce, in bytes ([`DEFAULT_MAX_DATAGRAM`]; use
    /// [`OSCJACK_MAX_DATAGRAM`] for OscJack/OscCore receivers on loopback if fewer parts matter).
    pub max_datagram: usize,
    /// Bundles or bare messages.
    pub packing: Packing,
}

impl OscConfig {
    /// Defaults of `profile`: default character, 1472-byte datagrams, bundled.
    pub fn new(profile: Profile) -> OscConfig {
        OscConfig {
            profile: ProfileOptions::default_for(profile),
            max_datagram: DEFAULT_MAX_DATAGRAM,
            packing: Packing::Bundled,
        }
    }

    /// Defaults of the `flame` profile.
    pub fn flame() -> OscConfig {
        OscConfig::new(Profile::Flame)
    }

    /// Defaults of the `arkit` profile.
    pub fn arkit() -> OscConfig {
        OscConfig::new(Profile::Arkit)
    }

    /// Defaults of the `vmc` profile.
    pub fn vmc() -> OscConfig {
        OscConfig::new(Profile::Vmc)
    }

    /// The same config with another character's namespace (no effect on `vmc`).
    pub fn with_character(mut self, character: &str) -> OscConfig {
        match &mut self.profile {
            ProfileOptions::Flame(o) => o.namespace = namespace_for(character),
            ProfileOptions::Arkit(o) => o.namespace = namespace_for(character),
            ProfileOptions::Vmc(_) => {}
        }
        self
    }

    /// A decoder configuration that accepts what this configuration sends.
    pub fn decoder(&self) -> DecoderConfig {
        let (namespace, names) = match &self.profile {
            ProfileOptions::Flame(o) => (Some(o.namespace.clone()), ShapeNames::default()),
            ProfileOptions::Arkit(o) => (Some(o.namespace.clone()), o.names.clone()),
            ProfileOptions::Vmc(o) => (None, o.names.clone()),
        };
        DecoderConfig {
            profile: self.profile.profile(),
            namespace,
            names,
        }
    }

    pub(crate) fn validate(&self) -> Result<()> {
        if !(MIN_DATAGRAM..=MAX_DATAGRAM_LIMIT).contains(&self.max_datagram) {
            return Err(Error::Config(format!(
                "max datagram size {} is outside {MIN_DATAGRAM}..={MAX_DATAGRAM_LIMIT}",
                self.max_datagram
            )));
        }
        match &self.profile {
            ProfileOptions::Flame(o) => validate_namespace(&o.namespace),
            ProfileOptions::Arkit(o) => {
                validate_namespace(&o.namespace)?;
                o.names.resolve().map(|_| ())
            }
            ProfileOptions::Vmc(o) => {
                let p = o.neck_position.iter().chain(&o.head_position);
                if p.clone().any(|v| !v.is_finite()) {
                    return Err(Error::Config("VMC bone positions must be finite".into()));
                }
                o.names.resolve().map(|_| ())
            }
        }
    }
}

/// What a [`super::Decoder`] accepts.
#[derive(Clone, Debug, PartialEq)]
pub struct DecoderConfig {
    /// Profile expected.
    pub profile: Profile,
    /// Namespace expected for `flame`/`arkit`; `None` accepts any, taken from each frame's
    /// header message.
    pub namespace: Option<String>,
    /// Shape names expected (matched ignoring ASCII case).
    pub names: ShapeNames,
}

impl DecoderConfig {
    /// Accept any namespace and the default names of `profile`.
    pub fn any(profile: Profile) -> DecoderConfig {
        DecoderConfig {
            profile,
            namespace: None,
            names: ShapeNames::default(),
        }
    }
}

/// Check an OSC address prefix: `/` then non-empty segments of printable ASCII without OSC
/// pattern characters, no trailing `/`.
pub(crate) fn validate_namespace(ns: &str) -> Result<()> {
    let bad = |why: &str| Err(Error::Config(format!("namespace `{ns}` {why}")));
    if !ns.starts_with('/') {
        return bad("must start with `/`");
    }
    if ns.len() > 256 {
        return bad("is longer than 256 bytes");
    }
    for seg in ns[1..].split('/') {
        if seg.is_empty() {
            return bad("has an empty segment or a trailing `/`");
        }
        if let Some(c) = seg
            .chars()
            .find(|c| !c.is_ascii_graphic() || " #*,?[]{}".contains(*c))
        {
            return bad(&format!("contains the character {c:?}"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn namespaces() {
        assert!(validate_namespace("/facecast/default").is_ok());
        assert!(validate_namespace("/a").is_ok());
        for bad in [
            "facecast", "/", "/a/", "/a//b", "/a b", "/a*", "/a/{x}", "/é",
        ] {
            assert!(validate_namespace(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn datagram_limits() {
        let mut c = OscConfig::flame();
        assert!(c.validate().is_ok());
        c.max_datagram = 100;
        assert!(c.validate().is_err());
        c.max_datagram = 70_000;
        assert!(c.validate().is_err());
    }

    #[test]
    fn profile_names() {
        for p in [Profile::Flame, Profile::Arkit, Profile::Vmc] {
            assert_eq!(p.name().parse::<Profile>().unwrap(), p);
        }
        assert!("osc".parse::<Profile>().is_err());
    }
}

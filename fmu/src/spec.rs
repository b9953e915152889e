//! The resolved description of a unit: its full variable table (with `time`), the
//! instantiation token, and the continuous-state layout. Built once per unit from its
//! [`UnitDef`] and shared read-only by all instances (no mutable global state).

use crate::model::{Causality, DependencyKind, UnitDef, Values, Var, VarType, Variability};
use crate::units::UNITS;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The file in an FMU's `resources/` folder that replaces parameters' start values (written
/// by `rotpen fmu build --params`, whose model description states the same values): one
/// `name = value` per line, `#` starts a comment.
pub const START_FILE: &str = "start_values.txt";

/// Log categories declared in every modelDescription.xml and accepted by SetDebugLogging.
/// The `logStatus*` categories are on by default; `logEvents` and `logCalls` are debug output.
pub const LOG_CATEGORIES: [(&str, &str); 6] = [
    ("logEvents", "Mode changes, events and steps"),
    ("logCalls", "Every FMI function call"),
    ("logStatusWarning", "Messages with status Warning"),
    ("logStatusDiscard", "Messages with status Discard"),
    ("logStatusError", "Messages with status Error"),
    ("logStatusFatal", "Messages with status Fatal"),
];

pub struct Spec {
    pub def: &'static UnitDef,
    /// All rows; index = value reference; `vars[0]` is `time`.
    pub vars: Vec<Var>,
    /// FMI2 GUID and FMI3 instantiationToken, derived from the table (changes with it).
    pub token: String,
    /// Value references of the continuous states, in state-vector order.
    pub states: Vec<usize>,
    /// Value references of their derivatives, same order.
    pub derivatives: Vec<usize>,
}

impl Spec {
    pub fn new(def: &'static UnitDef) -> Result<Self, String> {
        let mut vars = vec![Var::time()];
        vars.extend((def.variables)());
        let mut derivatives = Vec::new();
        let mut states = Vec::new();
        for (i, v) in vars.iter().enumerate() {
            if let Some(s) = v.derivative_of {
                if s >= vars.len()
                    || vars[s].ty != VarType::Real
                    || vars[s].variability != Variability::Continuous
                {
                    return Err(format!(
                        "{}: {} is the derivative of an invalid row {s}",
                        def.name, v.name
                    ));
                }
                derivatives.push(i);
                states.push(s);
            }
        }
        for v in &vars {
            let deps = v.dependencies.iter().flatten();
            for (k, &(d, kind)) in deps.clone().enumerate() {
                let known = d < vars.len()
                    && (vars[d].causality == Causality::Input || states.contains(&d));
                let unknown = v.causality == Causality::Output || v.derivative_of.is_some();
                if !unknown || !known {
                    return Err(format!(
                        "{}: {} declares a dependency on row {d}, which is not an input or a \
                         continuous state (or {} is not an output or a derivative)",
                        def.name, v.name, v.name
                    ));
                }
                if deps.clone().take(k).any(|&(e, _)| e == d) {
                    return Err(format!("{}: {} lists row {d} twice", def.name, v.name));
                }
                if kind == DependencyKind::Constant && v.ty != VarType::Real {
                    return Err(format!(
                        "{}: {} is not Real, so it cannot depend on row {d} with a constant factor",
                        def.name, v.name
                    ));
                }
            }
        }
        for (i, v) in vars.iter().enumerate() {
            if vars[..i].iter().any(|w| w.name == v.name) {
                return Err(format!("{}: duplicate variable name {}", def.name, v.name));
            }
            if v.has_start() {
                v.check(v.start)
                    .map_err(|e| format!("{}: start value invalid: {e}", def.name))?;
            }
        }
        if vars
            .iter()
            .skip(1)
            .any(|v| v.causality == Causality::Independent)
        {
            return Err(format!(
                "{}: only row 0 may be the independent variable",
                def.name
            ));
        }
        let token = token(def, &vars);
        Ok(Self {
            def,
            vars,
            token,
            states,
            derivatives,
        })
    }

    pub fn name(&self) -> &'static str {
        self.def.name
    }

    /// Start values of every row (calculated rows start at 0) and zeroed internal slots.
    pub fn start_values(&self) -> Values {
        Values {
            var: self
                .vars
                .iter()
                .map(|v| if v.has_start() { v.start } else { 0.0 })
                .collect(),
            internal: vec![0.0; self.def.n_internal],
        }
    }

    pub fn index(&self, name: &str) -> Option<usize> {
        self.vars.iter().position(|v| v.name == name)
    }

    /// [`Self::start_values`] with the parameters [`START_FILE`]'s `text` names set to its
    /// values, each checked against its row; an error names the line.
    pub fn start_values_with(&self, text: &str) -> Result<Values, String> {
        let mut v = self.start_values();
        for (n, line) in text.lines().enumerate() {
            let line = line.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let at = format!("{START_FILE} line {}", n + 1);
            let Some((name, value)) = line.split_once('=') else {
                return Err(format!("{at}: expected name = value, got {line:?}"));
            };
            let name = name.trim();
            let i = self
                .index(name)
                .filter(|&i| {
                    let row = &self.vars[i];
                    row.causality == Causality::Parameter && row.has_start()
                })
                .ok_or_else(|| format!("{at}: {name:?} is not a parameter of {}", self.name()))?;
            let x: f64 = value
                .trim()
                .parse()
                .map_err(|_| format!("{at}: {:?} is not a number", value.trim()))?;
            self.vars[i].check(x).map_err(|e| format!("{at}: {e}"))?;
            v.var[i] = x;
        }
        Ok(v)
    }

    /// The start values of an instance whose resources folder is `dir` (None: the importer
    /// gave none): with [`START_FILE`]'s values where the folder has one.
    pub fn start_values_in(&self, dir: Option<&Path>) -> Result<Values, String> {
        let Some(path) = dir.map(|d| d.join(START_FILE)).filter(|p| p.is_file()) else {
            return Ok(self.start_values());
        };
        let text = std::fs::read_to_string(&path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        self.start_values_with(&text)
    }
}

/// The folder an FMI 2 `fmuResourceLocation` names: a `file:` URI (`file:///path`,
/// `file://localhost/path` or `file:/path`, percent-encoded); None for another scheme.
pub fn resource_dir_of_uri(uri: &str) -> Option<PathBuf> {
    let rest = uri.strip_prefix("file:")?;
    let path = match rest.strip_prefix("//") {
        Some(r) => r.strip_prefix("localhost").unwrap_or(r),
        None => rest,
    };
    if !path.starts_with('/') {
        return None;
    }
    let bytes = path.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        let hex = |b: u8| (b as char).to_digit(16);
        match (
            bytes[i],
            bytes.get(i + 1).copied().and_then(hex),
            bytes.get(i + 2).copied().and_then(hex),
        ) {
            (b'%', Some(h), Some(l)) => {
                out.push((h * 16 + l) as u8);
                i += 3;
            }
            (b, _, _) => {
                out.push(b);
                i += 1;
            }
        }
    }
    use std::os::unix::ffi::OsStringExt;
    Some(PathBuf::from(std::ffi::OsString::from_vec(out)))
}

/// 128-bit FNV-1a of the unit name and a canonical dump of its table, as a GUID string.
fn token(def: &UnitDef, vars: &[Var]) -> String {
    let mut text = format!(
        "rotpen_fmu/{}/{}/{}",
        env!("CARGO_PKG_VERSION"),
        def.name,
        def.n_internal
    );
    for v in vars {
        text.push_str(&format!("|{v:?}"));
    }
    let fnv = |seed: u64| {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325 ^ seed;
        for b in text.bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
        h
    };
    let (a, b) = (fnv(0), fnv(0x9e37_79b9_7f4a_7c15));
    format!(
        "{{{:08x}-{:04x}-{:04x}-{:04x}-{:012x}}}",
        a >> 32,
        (a >> 16) & 0xffff,
        a & 0xffff,
        b >> 48,
        b & 0xffff_ffff_ffff
    )
}

/// The specs of all registered units, built on first use (immutable afterwards).
pub fn specs() -> &'static [Result<Spec, String>] {
    static SPECS: OnceLock<Vec<Result<Spec, String>>> = OnceLock::new();
    SPECS.get_or_init(|| UNITS.iter().map(|d| Spec::new(d)).collect())
}

pub fn by_name(name: &str) -> Option<&'static Spec> {
    specs()
        .iter()
        .filter_map(|s| s.as_ref().ok())
        .find(|s| s.name() == name)
}

pub fn by_token(token: &str) -> Option<&'static Spec> {
    specs()
        .iter()
        .filter_map(|s| s.as_ref().ok())
        .find(|s| s.token == token)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_start_file_replaces_parameters_and_names_what_it_refuses() {
        let spec = by_name("RotpenPlant").unwrap();
        let (m_p, fc) = (spec.index("m_p").unwrap(), spec.index("Fc_r").unwrap());
        let v = spec
            .start_values_with("# fitted\nm_p = 0.14\n\n Fc_r=2e-3  # rubbing\n")
            .unwrap();
        assert_eq!((v.var[m_p], v.var[fc]), (0.14, 2e-3));
        let mut want = spec.start_values();
        want.var[m_p] = 0.14;
        want.var[fc] = 2e-3;
        assert_eq!(v, want);
        for (text, says) in [
            ("m_p 0.14", "line 1: expected name = value"),
            ("\nnope = 1", "line 2: \"nope\" is not a parameter"),
            ("theta = 1", "\"theta\" is not a parameter"),
            ("m_p = heavy", "\"heavy\" is not a number"),
            ("m_p = -1", "m_p = -1 is below its minimum"),
        ] {
            let e = spec.start_values_with(text).unwrap_err();
            assert!(e.contains(says), "{text:?}: {e}");
        }
        assert_eq!(spec.start_values_in(None).unwrap(), spec.start_values());
        let missing = Path::new("/nonexistent/rotpen/resources");
        assert_eq!(
            spec.start_values_in(Some(missing)).unwrap(),
            spec.start_values()
        );
    }

    #[test]
    fn resource_uris_become_folders() {
        for (uri, want) in [
            ("file:///tmp/a%20b/resources/", Some("/tmp/a b/resources/")),
            ("file://localhost/tmp/r", Some("/tmp/r")),
            ("file:/tmp/r", Some("/tmp/r")),
            ("file:///tmp/100%", Some("/tmp/100%")),
            ("http://example.com/r", None),
            ("file://host/r", None),
        ] {
            assert_eq!(resource_dir_of_uri(uri), want.map(PathBuf::from), "{uri}");
        }
    }
}

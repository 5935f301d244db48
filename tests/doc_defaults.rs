//! The defaults that the config structs' field docs state, against the code's.
//!
//! Every pub field of a covered struct ends its doc with a line
//! ``/// Default: `<value>`.`` (for [`TrackConfig`], optionally with
//! ``(under a N ms budget: `<value>`)``). This test reads the structs' sources, takes each such
//! value and compares it with the field of the struct's real default, read from its `Debug`
//! output (or, for [`JacobianScratch`], from its switches), so a doc that drifts from the code
//! fails here. A pub field with no `Default:` line fails too, unless it is listed in
//! [`NO_DEFAULT_LINE`] with the reason; and a struct elsewhere in `src/` whose docs state
//! defaults this way fails until it is covered here.

use facetrack::aaaam::AaaamConfig;
use facetrack::capture::CaptureOptions;
use facetrack::fit::detect::DetectorConfig;
use facetrack::fit::features::FeatureOptions;
use facetrack::fit::image::{IMAGE_EXPRESSION_PRIOR, IMAGE_FEATURE_WEIGHT, ImageFitConfig};
use facetrack::fit::jacobian::JacobianScratch;
use facetrack::fit::landmarks::LandmarkFitOptions;
use facetrack::fit::solve::FitOptions;
use facetrack::pipeline::TrackConfig;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

// ---------------------------------------------------------------------------------------------
// Values: a small parser for Rust literals as `Debug` prints them and as the docs write them.

#[derive(Clone, Debug)]
enum Value {
    Num(f64),
    Bool(bool),
    Str(String),
    /// A bare identifier: `None`, a unit variant, `NaN`, `inf`.
    Ident(String),
    /// `[a, b]` or `(a, b)`.
    Seq(Vec<Value>),
    /// `Some(x)`, `Name(a, b)`.
    Call(String, Vec<Value>),
    /// `Name { field: value, .. }`.
    Struct(String, Vec<(String, Value)>),
}

impl std::fmt::Display for Value {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        let list = |f: &mut std::fmt::Formatter, v: &[Value]| {
            let items: Vec<String> = v.iter().map(Value::to_string).collect();
            write!(f, "{}", items.join(", "))
        };
        match self {
            Value::Num(x) => write!(f, "{x}"),
            Value::Bool(b) => write!(f, "{b}"),
            Value::Str(s) => write!(f, "{s:?}"),
            Value::Ident(s) => write!(f, "{s}"),
            Value::Seq(v) => {
                write!(f, "[")?;
                list(f, v)?;
                write!(f, "]")
            }
            Value::Call(n, v) => {
                write!(f, "{n}(")?;
                list(f, v)?;
                write!(f, ")")
            }
            Value::Struct(n, v) => {
                let items: Vec<String> = v.iter().map(|(k, x)| format!("{k}: {x}")).collect();
                write!(f, "{n} {{ {} }}", items.join(", "))
            }
        }
    }
}

struct Parser<'a> {
    s: &'a [u8],
    i: usize,
}

impl<'a> Parser<'a> {
    fn parse(text: &'a str) -> Result<Value, String> {
        let mut p = Parser {
            s: text.as_bytes(),
            i: 0,
        };
        let v = p.value()?;
        p.ws();
        if p.i != p.s.len() {
            return Err(format!("trailing text at {} in {text:?}", p.i));
        }
        Ok(v)
    }

    fn ws(&mut self) {
        while self.i < self.s.len() && self.s[self.i].is_ascii_whitespace() {
            self.i += 1;
        }
    }

    fn peek(&mut self) -> Option<u8> {
        self.ws();
        self.s.get(self.i).copied()
    }

    fn eat(&mut self, c: u8) -> Result<(), String> {
        if self.peek() == Some(c) {
            self.i += 1;
            Ok(())
        } else {
            Err(format!(
                "expected {:?} at {} in {:?}",
                c as char,
                self.i,
                String::from_utf8_lossy(self.s)
            ))
        }
    }

    /// Items up to `close`, separated by commas (a trailing comma allowed).
    fn items<T>(
        &mut self,
        close: u8,
        mut item: impl FnMut(&mut Self) -> Result<T, String>,
    ) -> Result<Vec<T>, String> {
        let mut out = Vec::new();
        loop {
            if self.peek() == Some(close) {
                self.i += 1;
                return Ok(out);
            }
            out.push(item(self)?);
            if self.peek() == Some(b',') {
                self.i += 1;
            } else {
                self.eat(close)?;
                return Ok(out);
            }
        }
    }

    fn ident(&mut self) -> String {
        self.ws();
        let start = self.i;
        loop {
            while self.i < self.s.len()
                && (self.s[self.i].is_ascii_alphanumeric() || self.s[self.i] == b'_')
            {
                self.i += 1;
            }
            // A path (`a::B`) goes on; a single `:` ends a field's name.
            if self.s[self.i..].starts_with(b"::") {
                self.i += 2;
            } else {
                break;
            }
        }
        String::from_utf8_lossy(&self.s[start..self.i]).into_owned()
    }

    fn value(&mut self) -> Result<Value, String> {
        match self.peek() {
            None => Err("unexpected end".into()),
            Some(b'[') => {
                self.i += 1;
                Ok(Value::Seq(self.items(b']', Self::value)?))
            }
            Some(b'(') => {
                self.i += 1;
                Ok(Value::Seq(self.items(b')', Self::value)?))
            }
            Some(b'"') => {
                self.i += 1;
                let mut out = String::new();
                while let Some(&c) = self.s.get(self.i) {
                    self.i += 1;
                    match c {
                        b'"' => return Ok(Value::Str(out)),
                        b'\\' => {
                            let e = *self.s.get(self.i).ok_or("unterminated string")?;
                            self.i += 1;
                            out.push(match e {
                                b'n' => '\n',
                                b't' => '\t',
                                e => e as char,
                            });
                        }
                        c => out.push(c as char),
                    }
                }
                Err("unterminated string".into())
            }
            Some(c) if c.is_ascii_digit() || c == b'-' || c == b'+' || c == b'.' => {
                let start = self.i;
                self.i += 1;
                while let Some(&c) = self.s.get(self.i) {
                    let exponent_sign =
                        (c == b'-' || c == b'+') && matches!(self.s[self.i - 1], b'e' | b'E');
                    if c.is_ascii_digit() || b"._eE".contains(&c) || exponent_sign {
                        self.i += 1;
                    } else {
                        break;
                    }
                }
                let text: String = String::from_utf8_lossy(&self.s[start..self.i])
                    .chars()
                    .filter(|&c| c != '_')
                    .collect();
                text.parse::<f64>()
                    .map(Value::Num)
                    .map_err(|e| format!("bad number {text:?}: {e}"))
            }
            Some(c) if c.is_ascii_alphabetic() || c == b'_' => {
                let name = self.ident();
                match self.peek() {
                    Some(b'(') => {
                        self.i += 1;
                        Ok(Value::Call(name, self.items(b')', Self::value)?))
                    }
                    Some(b'{') => {
                        self.i += 1;
                        let fields = self.items(b'}', |p| {
                            let f = p.ident();
                            p.eat(b':')?;
                            Ok((f, p.value()?))
                        })?;
                        Ok(Value::Struct(name, fields))
                    }
                    _ => Ok(match name.as_str() {
                        "true" => Value::Bool(true),
                        "false" => Value::Bool(false),
                        _ => Value::Ident(name),
                    }),
                }
            }
            Some(c) => Err(format!(
                "unexpected {:?} in {:?}",
                c as char,
                String::from_utf8_lossy(self.s)
            )),
        }
    }
}

/// Equal as values: numbers within a relative 1e-6 (`2e-3` is `0.002`, `5` is `5.0`; an f32
/// printed by `Debug` is the shortest decimal that reads back as it).
fn same(a: &Value, b: &Value) -> bool {
    use Value::*;
    match (a, b) {
        (Num(x), Num(y)) => x == y || (x - y).abs() <= 1e-6 * x.abs().max(y.abs()),
        (Bool(x), Bool(y)) => x == y,
        (Str(x), Str(y)) | (Ident(x), Ident(y)) => x == y,
        (Seq(x), Seq(y)) => x.len() == y.len() && x.iter().zip(y).all(|(a, b)| same(a, b)),
        (Call(n, x), Call(m, y)) => {
            n == m && x.len() == y.len() && x.iter().zip(y).all(|(a, b)| same(a, b))
        }
        (Struct(n, x), Struct(m, y)) => {
            n == m
                && x.len() == y.len()
                && x.iter().zip(y).all(|((f, a), (g, b))| f == g && same(a, b))
        }
        _ => false,
    }
}

/// The fields of a struct's `Debug` output, by name, as text.
fn debug_fields(debug: &str) -> BTreeMap<String, Value> {
    match Parser::parse(debug) {
        Ok(Value::Struct(_, fields)) => fields.into_iter().collect(),
        other => panic!("not a struct's Debug output ({other:?}): {debug}"),
    }
}

// ---------------------------------------------------------------------------------------------
// Sources: the pub fields of a struct and their docs.

/// One pub field of a struct and its doc lines (without `///`).
struct Field {
    name: String,
    docs: Vec<String>,
    line: usize,
}

/// The pub fields of `pub struct <name> {` in `src`, with their docs; `None` if it is not there.
fn pub_fields(src: &str, name: &str) -> Option<Vec<Field>> {
    let head = format!("pub struct {name} {{");
    let mut lines = src.lines().enumerate();
    lines.by_ref().find(|(_, l)| l.trim() == head)?;
    let mut fields = Vec::new();
    let mut docs = Vec::new();
    for (n, l) in lines {
        let t = l.trim();
        if l.starts_with('}') {
            return Some(fields);
        }
        if let Some(d) = t.strip_prefix("///") {
            docs.push(d.strip_prefix(' ').unwrap_or(d).to_string());
        } else if t.starts_with("//") || t.starts_with("#[") || t.is_empty() {
            // Comments, attributes and blank lines between a doc and its field.
        } else if let Some(rest) = t.strip_prefix("pub ") {
            let field = rest.split(':').next().unwrap().trim().to_string();
            fields.push(Field {
                name: field,
                docs: std::mem::take(&mut docs),
                line: n + 1,
            });
        } else {
            // A private (or `pub(crate)`) field: its docs are not checked.
            docs.clear();
        }
    }
    panic!("`{head}` is not closed");
}

/// A field's stated default: the value, and for a budget variant the budget (ms) and the
/// value under it.
struct Stated {
    value: Value,
    under_budget: Option<(f32, Value)>,
}

/// The backticked spans of `line`.
fn backticked(line: &str) -> Vec<&str> {
    line.split('`').skip(1).step_by(2).collect()
}

/// Parses a field's `Default:` line; `Ok(None)` when it has none. The line must be the doc's
/// last, and there must be only one.
fn stated(f: &Field) -> Result<Option<Stated>, String> {
    let at: Vec<usize> = (0..f.docs.len())
        .filter(|&i| f.docs[i].contains("Default:"))
        .collect();
    let Some(&i) = at.first() else {
        return Ok(None);
    };
    if at.len() > 1 {
        return Err("more than one `Default:` line".into());
    }
    if i + 1 != f.docs.len() {
        return Err("the `Default:` line is not the doc's last".into());
    }
    let line = f.docs[i].trim();
    let rest = line.strip_prefix("Default: `").ok_or_else(|| {
        format!("malformed `Default:` line {line:?} (expected \"Default: `value`\")")
    })?;
    let spans = backticked(line);
    let value = Parser::parse(spans[0]).map_err(|e| format!("value {:?}: {e}", spans[0]))?;
    let after = &rest[spans[0].len() + 1..];
    let mut under_budget = None;
    if let Some(b) = after.find("(under a ") {
        let tail = &after[b + "(under a ".len()..];
        let ms = tail
            .split_once(" ms budget: `")
            .ok_or_else(|| format!("malformed budget variant in {line:?}"))?
            .0;
        let ms: f32 = ms
            .parse()
            .map_err(|e| format!("budget {ms:?} in {line:?}: {e}"))?;
        let v = spans
            .get(1)
            .ok_or_else(|| format!("no budget value in {line:?}"))?;
        let v = Parser::parse(v).map_err(|e| format!("budget value {v:?}: {e}"))?;
        under_budget = Some((ms, v));
    }
    if spans.len() != 1 + under_budget.is_some() as usize {
        return Err(format!(
            "{line:?}: a backticked value besides the default and a budget variant \
             (only \"(under a N ms budget: `value`)\" is checked)"
        ));
    }
    if !line.ends_with('.') {
        return Err(format!("{line:?} does not end with a full stop"));
    }
    Ok(Some(Stated {
        value,
        under_budget,
    }))
}

// ---------------------------------------------------------------------------------------------
// The covered structs.

/// Pub fields of covered structs that state no `Default:` line, with the reason.
const NO_DEFAULT_LINE: &[(&str, &str, &str)] = &[
    (
        "ImageFitConfig",
        "solver",
        "a nested config: FitOptions's own with IMAGE_EXPRESSION_PRIOR (checked below)",
    ),
    (
        "ImageFitConfig",
        "detector",
        "a nested config: DetectorConfig's own (checked below)",
    ),
    (
        "ImageFitConfig",
        "features",
        "a nested config: FeatureOptions's own with IMAGE_FEATURE_WEIGHT (checked below)",
    ),
    (
        "FitOptions",
        "features",
        "a nested config: FeatureOptions's own (checked below)",
    ),
    (
        "CaptureOptions",
        "ffmpeg",
        "from the environment ($FACETRACK_FFMPEG), not a constant",
    ),
    (
        "CaptureOptions",
        "ffprobe",
        "from the environment ($FACETRACK_FFPROBE), not a constant",
    ),
];

/// One covered struct: its source file, and its default's fields by name.
struct Covered {
    name: &'static str,
    file: &'static str,
    src: &'static str,
    fields: BTreeMap<String, Value>,
    /// The same at a budget, for the `(under a N ms budget: ...)` variants (TrackConfig only).
    at_budget: Option<fn(f32) -> BTreeMap<String, Value>>,
}

fn track_at_budget(ms: f32) -> BTreeMap<String, Value> {
    debug_fields(&format!("{:?}", TrackConfig::from_budget(ms)))
}

fn covered() -> Vec<Covered> {
    let model = facetrack::model::embedded().expect("the embedded model");
    let scratch = JacobianScratch::new(&model);
    // JacobianScratch has no `Debug`: its public switches, by hand (a pub field missing here
    // fails as unchecked).
    let scratch_fields = [
        ("expression_normals", scratch.expression_normals),
        ("identity_normals", scratch.identity_normals),
    ]
    .into_iter()
    .map(|(n, v)| (n.to_string(), Value::Bool(v)))
    .collect();
    macro_rules! src {
        ($path:literal) => {
            ($path, include_str!(concat!("../", $path)))
        };
    }
    let of = |name, (file, src), fields| Covered {
        name,
        file,
        src,
        fields,
        at_budget: None,
    };
    vec![
        Covered {
            at_budget: Some(track_at_budget),
            ..of(
                "TrackConfig",
                src!("src/pipeline/mod.rs"),
                debug_fields(&format!("{:?}", TrackConfig::default())),
            )
        },
        of(
            "FitOptions",
            src!("src/fit/solve.rs"),
            debug_fields(&format!("{:?}", FitOptions::default())),
        ),
        of(
            "FrontendConfig",
            src!("src/frontend/mod.rs"),
            debug_fields(&format!(
                "{:?}",
                facetrack::frontend::FrontendConfig::default()
            )),
        ),
        of(
            "FeatureOptions",
            src!("src/fit/features.rs"),
            debug_fields(&format!("{:?}", FeatureOptions::default())),
        ),
        of(
            "ImageFitConfig",
            src!("src/fit/image.rs"),
            debug_fields(&format!("{:?}", ImageFitConfig::default())),
        ),
        of(
            "DetectorConfig",
            src!("src/fit/detect.rs"),
            debug_fields(&format!("{:?}", DetectorConfig::default())),
        ),
        of(
            "LandmarkFitOptions",
            src!("src/fit/landmarks.rs"),
            debug_fields(&format!("{:?}", LandmarkFitOptions::default())),
        ),
        of(
            "AaaamConfig",
            src!("src/aaaam/mod.rs"),
            debug_fields(&format!("{:?}", AaaamConfig::default())),
        ),
        of(
            "CaptureOptions",
            src!("src/capture/mod.rs"),
            debug_fields(&format!("{:?}", CaptureOptions::default())),
        ),
        of(
            "JacobianScratch",
            src!("src/fit/jacobian.rs"),
            scratch_fields,
        ),
        of(
            "OneEuroConfig",
            src!("src/output/smooth.rs"),
            debug_fields(&format!(
                "{:?}",
                facetrack::output::smooth::OneEuroConfig::default()
            )),
        ),
        of(
            "PostConfig",
            src!("src/output/post.rs"),
            debug_fields(&format!(
                "{:?}",
                facetrack::output::post::PostConfig::default()
            )),
        ),
    ]
}

/// Everything wrong with the covered structs' stated defaults, one line each.
fn problems(structs: &[Covered]) -> Vec<String> {
    let mut out = Vec::new();
    for c in structs {
        let fields = pub_fields(c.src, c.name)
            .unwrap_or_else(|| panic!("no `pub struct {} {{` in {}", c.name, c.file));
        assert!(!fields.is_empty(), "{}: no pub fields found", c.name);
        for f in &fields {
            let at = format!("{}:{} {}::{}", c.file, f.line, c.name, f.name);
            let exempt = NO_DEFAULT_LINE
                .iter()
                .any(|&(s, n, _)| s == c.name && n == f.name);
            // The old style, "(default 5)" inside the prose, is what drifted.
            for d in &f.docs {
                if d.contains("(default ") || d.contains("; default ") {
                    out.push(format!(
                        "{at}: states a default in the prose ({d:?}); use a last line \
                         \"Default: `value`.\""
                    ));
                }
            }
            let stated = match stated(f) {
                Ok(Some(s)) => s,
                Ok(None) if exempt => continue,
                Ok(None) => {
                    out.push(format!(
                        "{at}: no \"Default: `value`.\" line (document it, or list it in \
                         NO_DEFAULT_LINE with the reason)"
                    ));
                    continue;
                }
                Err(e) => {
                    out.push(format!("{at}: {e}"));
                    continue;
                }
            };
            if exempt {
                out.push(format!(
                    "{at}: listed in NO_DEFAULT_LINE but states a default: take it off the list"
                ));
            }
            let Some(actual) = c.fields.get(&f.name) else {
                out.push(format!(
                    "{at}: states a default, but the test has no value for the field"
                ));
                continue;
            };
            if !same(&stated.value, actual) {
                out.push(format!(
                    "{at}: the doc says Default: `{}`, the code's default is `{actual}`",
                    stated.value
                ));
            }
            if let Some((ms, under)) = &stated.under_budget {
                let Some(at_budget) = c.at_budget else {
                    out.push(format!("{at}: a budget variant, but {} has none", c.name));
                    continue;
                };
                // Under the budget: the variant. At it: the plain default (so the stated
                // threshold is the code's).
                let below = at_budget(ms - ms * 1e-4);
                if !same(under, &below[&f.name]) {
                    out.push(format!(
                        "{at}: the doc says `{under}` under a {ms} ms budget, \
                         from_budget({}) gives `{}`",
                        ms - ms * 1e-4,
                        below[&f.name]
                    ));
                }
                let at_ms = at_budget(*ms);
                if !same(&stated.value, &at_ms[&f.name]) {
                    out.push(format!(
                        "{at}: the doc's variant is for under {ms} ms, but from_budget({ms}) \
                         gives `{}`, not the default `{}`",
                        at_ms[&f.name], stated.value
                    ));
                }
            }
        }
        for &(s, n, _) in NO_DEFAULT_LINE {
            if s == c.name && !fields.iter().any(|f| f.name == n) {
                out.push(format!(
                    "NO_DEFAULT_LINE lists {s}::{n}, which is not a pub field"
                ));
            }
        }
    }
    out
}

#[test]
fn documented_defaults_are_the_code_defaults() {
    let problems = problems(&covered());
    assert!(
        problems.is_empty(),
        "field docs and defaults disagree:\n{}",
        problems.join("\n")
    );
}

#[test]
fn nested_configs_default_to_their_own_defaults() {
    let c = ImageFitConfig::default();
    assert_eq!(c.detector, DetectorConfig::default());
    let solver = FitOptions {
        expression_prior: IMAGE_EXPRESSION_PRIOR,
        ..FitOptions::default()
    };
    assert_eq!(format!("{:?}", c.solver), format!("{solver:?}"));
    assert_eq!(FitOptions::default().features, FeatureOptions::default());
    assert_eq!(
        c.features,
        FeatureOptions {
            weight: IMAGE_FEATURE_WEIGHT,
            ..FeatureOptions::default()
        }
    );
}

/// Every struct in `src/` whose field docs state a default this way is covered above.
#[test]
fn every_struct_with_default_lines_is_covered() {
    fn rs_files(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                rs_files(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    rs_files(&root.join("src"), &mut files);
    let covered: Vec<&str> = covered().iter().map(|c| c.name).collect();
    let mut missing = Vec::new();
    for path in files {
        let src = std::fs::read_to_string(&path).unwrap();
        let mut current: Option<&str> = None;
        for (n, l) in src.lines().enumerate() {
            if let Some(name) = l
                .trim()
                .strip_prefix("pub struct ")
                .and_then(|r| r.strip_suffix(" {"))
            {
                current = Some(name.split('<').next().unwrap());
            } else if l.starts_with('}') {
                current = None;
            }
            if l.trim().starts_with("/// Default: `") {
                let rel = path.strip_prefix(root).unwrap().display();
                match current {
                    Some(s) if covered.contains(&s) => {}
                    Some(s) => missing.push(format!("{rel}:{}: {s}", n + 1)),
                    None => missing.push(format!("{rel}:{}: outside a pub struct", n + 1)),
                }
            }
        }
    }
    assert!(
        missing.is_empty(),
        "`Default:` lines that tests/doc_defaults.rs does not check (add the struct to \
         covered()):\n{}",
        missing.join("\n")
    );
}

/// The parser and the comparison the checks above rest on.
#[test]
fn values_compare_as_values() {
    let v = |s| Parser::parse(s).unwrap();
    assert!(same(&v("2e-3"), &v("0.002")));
    assert!(same(&v("5"), &v("5.0")));
    assert!(same(&v("1e-3"), &Value::Num(1e-3_f32 as f64)));
    assert!(!same(&v("10"), &v("2.0")));
    assert!(!same(&v("0.5"), &v("0.05")));
    assert!(same(&v("[4, 6]"), &v("[4, 6]")));
    assert!(!same(&v("[4, 6]"), &v("[4, 7]")));
    assert!(!same(&v("[4]"), &v("[4, 6]")));
    assert!(same(&v("[]"), &v("[]")));
    assert!(same(&v("None"), &v("None")));
    assert!(!same(&v("None"), &v("Some(1)")));
    assert!(same(&v("true"), &v("true")));
    assert!(!same(&v("true"), &v("false")));
    let f =
        debug_fields(r#"A { a: 1.5, b: [1, 2], c: Some((3, 0.5)), d: "x\"y", e: B { f: -1e-5 } }"#);
    assert!(same(&f["c"], &v("Some((3, 0.5))")));
    assert!(same(&f["d"], &Value::Str("x\"y".into())));
    assert!(same(&f["e"], &v("B { f: -0.00001 }")));

    // A drifted doc is found: the stated value, a budget variant, and a missing line.
    let src = "pub struct TrackConfig {\n    /// Samples.\n    /// Default: `1200` (under a 15 ms budget: `800`).\n    pub samples: usize,\n    /// Jump.\n    /// Default: `10`.\n    pub residual_jump: f32,\n    /// Undocumented.\n    pub budget_ms: f32,\n}\n";
    let c = Covered {
        name: "TrackConfig",
        file: "test",
        src,
        fields: debug_fields(&format!("{:?}", TrackConfig::default())),
        at_budget: Some(track_at_budget),
    };
    let p = problems(&[c]);
    assert_eq!(p.len(), 3, "{p:#?}");
    assert!(
        p[0].contains("samples") && p[0].contains("under a 15 ms budget"),
        "{p:#?}"
    );
    assert!(p[1].contains("residual_jump"), "{p:#?}");
    assert!(
        p[2].contains("budget_ms") && p[2].contains("no \"Default"),
        "{p:#?}"
    );
}

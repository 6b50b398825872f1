//! Stage settings: one declaration per setting (docs/runtime.md, "Stage
//! kinds").
//!
//! Each stage kind declares its settings once, as a `&[Setting]` in its
//! [`super::StageSpec`]: name, type, default, unit and meaning. The same list
//! drives the unknown-key check with its "did you mean" hint, `railnav stages
//! KIND`, and the typed reader [`Settings`] through which builders read their
//! table. Reading a setting the kind does not declare (or as another type than
//! declared) is a programming error and panics, so the registry test that
//! builds every kind finds it.

use super::SettingError;

/// The value type of a setting, as the pipeline file writes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ty {
    /// A string (a name or one of a few words).
    Str,
    /// A path string, relative to the pipeline file unless said otherwise.
    Path,
    /// A number (integer or float).
    Number,
    /// A non-negative integer.
    Count,
    /// `true` or `false`.
    Bool,
    /// A TOML value whose shape the meaning describes (array, table).
    Value,
}

impl Ty {
    pub fn name(self) -> &'static str {
        match self {
            Ty::Str => "string",
            Ty::Path => "path",
            Ty::Number => "number",
            Ty::Count => "integer ≥ 0",
            Ty::Bool => "bool",
            Ty::Value => "value",
        }
    }
}

/// What a setting is when the stage table leaves it out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DefaultIs {
    /// The stage table must give it.
    Required,
    /// Absent means what the text says (no value is assumed).
    Unset(&'static str),
    Number(f64),
    Count(u64),
    Bool(bool),
    Str(&'static str),
    /// A default the builder works out (the text says how).
    Derived(&'static str),
}

impl DefaultIs {
    /// As `railnav stages KIND` prints it.
    pub fn text(&self) -> String {
        match self {
            DefaultIs::Required => "required".into(),
            DefaultIs::Unset(t) | DefaultIs::Derived(t) => (*t).into(),
            DefaultIs::Number(x) => format!("{x}"),
            DefaultIs::Count(n) => format!("{n}"),
            DefaultIs::Bool(b) => format!("{b}"),
            DefaultIs::Str(s) => format!("\"{s}\""),
        }
    }
}

/// One declared setting of a stage kind.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setting {
    pub name: &'static str,
    pub ty: Ty,
    pub default: DefaultIs,
    /// Unit of a number ("" when it has none).
    pub unit: &'static str,
    /// One line: what it does.
    pub meaning: &'static str,
}

impl Setting {
    pub const fn new(
        name: &'static str,
        ty: Ty,
        default: DefaultIs,
        unit: &'static str,
        meaning: &'static str,
    ) -> Self {
        Self {
            name,
            ty,
            default,
            unit,
            meaning,
        }
    }
}

/// The names of `decl`, in declaration order.
pub fn names(decl: &[Setting]) -> Vec<&'static str> {
    decl.iter().map(|s| s.name).collect()
}

/// `decl` as a Markdown table (`railnav stages KIND`).
pub fn settings_table(decl: &[Setting]) -> String {
    let mut t =
        String::from("| setting | type | default | unit | meaning |\n|---|---|---|---|---|\n");
    for s in decl {
        t += &format!(
            "| `{}` | {} | {} | {} | {} |\n",
            s.name,
            s.ty.name(),
            s.default.text(),
            if s.unit.is_empty() { "–" } else { s.unit },
            s.meaning
        );
    }
    t
}

const ANY: &[Ty] = &[
    Ty::Str,
    Ty::Path,
    Ty::Number,
    Ty::Count,
    Ty::Bool,
    Ty::Value,
];

/// A stage table read through its kind's declaration.
#[derive(Debug, Clone, Copy)]
pub struct Settings<'a> {
    table: &'a toml::Table,
    kind: &'static str,
    decl: &'static [Setting],
}

impl<'a> Settings<'a> {
    /// Rejects keys `decl` does not declare (with a "did you mean" hint).
    pub fn check(
        table: &'a toml::Table,
        kind: &'static str,
        decl: &'static [Setting],
    ) -> Result<Self, SettingError> {
        check_keys(table, &names(decl))?;
        Ok(Self { table, kind, decl })
    }

    /// The stage table itself (for builders that deserialize it whole).
    pub fn table(&self) -> &'a toml::Table {
        self.table
    }

    /// The declaration of `key`; panics if the kind does not declare it as
    /// one of `tys` (a builder reading what its kind does not declare).
    fn declared(&self, key: &str, tys: &[Ty]) -> &'static Setting {
        match self.decl.iter().find(|s| s.name == key) {
            Some(s) if tys.contains(&s.ty) => s,
            Some(s) => panic!(
                "stage kind `{}` reads setting `{key}` as {:?}, but declares it {:?}",
                self.kind, tys, s.ty
            ),
            None => panic!(
                "stage kind `{}` reads setting `{key}`, which it does not declare",
                self.kind
            ),
        }
    }

    /// The declared default of `key` (panics if undeclared).
    pub fn default_of(&self, key: &str) -> DefaultIs {
        self.declared(key, ANY).default
    }

    /// The raw value of a declared setting of any type.
    pub fn value(&self, key: &str) -> Option<&'a toml::Value> {
        self.declared(key, ANY);
        self.table.get(key)
    }

    pub fn str(&self, key: &str) -> Result<Option<&'a str>, SettingError> {
        self.declared(key, &[Ty::Str, Ty::Path]);
        setting::str(self.table, key)
    }

    /// A string setting with a declared `DefaultIs::Str`.
    pub fn str_or_default(&self, key: &str) -> Result<&'a str, SettingError> {
        match self.declared(key, &[Ty::Str, Ty::Path]).default {
            DefaultIs::Str(d) => Ok(setting::str(self.table, key)?.unwrap_or(d)),
            d => panic!(
                "setting `{key}` of `{}` declares no string default ({d:?})",
                self.kind
            ),
        }
    }

    pub fn req_str(&self, key: &str) -> Result<&'a str, SettingError> {
        self.declared(key, &[Ty::Str, Ty::Path]);
        setting::req_str(self.table, key)
    }

    pub fn opt_f64(&self, key: &str) -> Result<Option<f64>, SettingError> {
        self.declared(key, &[Ty::Number]);
        setting::f64(self.table, key)
    }

    /// A number setting, its declared `DefaultIs::Number` when absent.
    pub fn f64(&self, key: &str) -> Result<f64, SettingError> {
        match self.declared(key, &[Ty::Number]).default {
            DefaultIs::Number(d) => Ok(setting::f64(self.table, key)?.unwrap_or(d)),
            d => panic!(
                "setting `{key}` of `{}` declares no number default ({d:?})",
                self.kind
            ),
        }
    }

    pub fn opt_u64(&self, key: &str) -> Result<Option<u64>, SettingError> {
        self.declared(key, &[Ty::Count]);
        setting::u64(self.table, key)
    }

    /// A count setting, its declared `DefaultIs::Count` when absent.
    pub fn u64(&self, key: &str) -> Result<u64, SettingError> {
        match self.declared(key, &[Ty::Count]).default {
            DefaultIs::Count(d) => Ok(setting::u64(self.table, key)?.unwrap_or(d)),
            d => panic!(
                "setting `{key}` of `{}` declares no count default ({d:?})",
                self.kind
            ),
        }
    }

    pub fn opt_bool(&self, key: &str) -> Result<Option<bool>, SettingError> {
        self.declared(key, &[Ty::Bool]);
        setting::bool(self.table, key)
    }

    /// A bool setting, its declared `DefaultIs::Bool` when absent.
    pub fn bool(&self, key: &str) -> Result<bool, SettingError> {
        match self.declared(key, &[Ty::Bool]).default {
            DefaultIs::Bool(d) => Ok(setting::bool(self.table, key)?.unwrap_or(d)),
            d => panic!(
                "setting `{key}` of `{}` declares no bool default ({d:?})",
                self.kind
            ),
        }
    }
}

/// Reject settings keys not in `allowed`.
pub fn check_keys(settings: &toml::Table, allowed: &[&str]) -> Result<(), SettingError> {
    for k in settings.keys() {
        if !allowed.contains(&k.as_str()) {
            let hint = did_you_mean(k, allowed.iter().copied())
                .map(|m| format!("; did you mean `{m}`?"))
                .unwrap_or_default();
            return Err(SettingError::new(
                k,
                format!(
                    "unknown key (expected one of: {}){hint}",
                    allowed.join(", ")
                ),
            ));
        }
    }
    Ok(())
}

pub use crate::io::suggest::did_you_mean;

/// Typed accessors of a raw table that fail with a [`SettingError`]
/// ([`Settings`] reads through these).
pub mod setting {
    use super::SettingError;

    pub fn str<'a>(t: &'a toml::Table, key: &str) -> Result<Option<&'a str>, SettingError> {
        match t.get(key) {
            None => Ok(None),
            Some(toml::Value::String(s)) => Ok(Some(s)),
            Some(_) => Err(SettingError::new(key, "expected a string")),
        }
    }
    pub fn req_str<'a>(t: &'a toml::Table, key: &str) -> Result<&'a str, SettingError> {
        str(t, key)?.ok_or_else(|| SettingError::new(key, "missing (expected a string)"))
    }
    pub fn f64(t: &toml::Table, key: &str) -> Result<Option<f64>, SettingError> {
        match t.get(key) {
            None => Ok(None),
            Some(toml::Value::Float(x)) => Ok(Some(*x)),
            Some(toml::Value::Integer(i)) => Ok(Some(*i as f64)),
            Some(_) => Err(SettingError::new(key, "expected a number")),
        }
    }
    pub fn u64(t: &toml::Table, key: &str) -> Result<Option<u64>, SettingError> {
        match t.get(key) {
            None => Ok(None),
            Some(toml::Value::Integer(i)) if *i >= 0 => Ok(Some(*i as u64)),
            Some(_) => Err(SettingError::new(key, "expected a non-negative integer")),
        }
    }
    pub fn bool(t: &toml::Table, key: &str) -> Result<Option<bool>, SettingError> {
        match t.get(key) {
            None => Ok(None),
            Some(toml::Value::Boolean(b)) => Ok(Some(*b)),
            Some(_) => Err(SettingError::new(key, "expected true or false")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DECL: &[Setting] = &[
        Setting::new("count", Ty::Count, DefaultIs::Count(7), "", "how many"),
        Setting::new("dt_s", Ty::Number, DefaultIs::Number(0.5), "s", "interval"),
    ];

    #[test]
    fn a_declared_default_applies_when_the_key_is_absent() {
        let t = toml::Table::new();
        let s = Settings::check(&t, "k", DECL).unwrap();
        assert_eq!(s.u64("count").unwrap(), 7);
        assert_eq!(s.f64("dt_s").unwrap(), 0.5);
    }

    #[test]
    fn an_undeclared_key_in_the_table_is_named_with_a_hint() {
        let t: toml::Table = toml::from_str("cuont = 3").unwrap();
        let e = Settings::check(&t, "k", DECL).unwrap_err();
        assert_eq!(e.key, "cuont");
        assert_eq!(
            e.message,
            "unknown key (expected one of: count, dt_s); did you mean `count`?"
        );
    }

    #[test]
    #[should_panic(expected = "does not declare")]
    fn reading_an_undeclared_setting_panics() {
        let t = toml::Table::new();
        let _ = Settings::check(&t, "k", DECL).unwrap().opt_bool("live");
    }

    #[test]
    #[should_panic(expected = "declares it Count")]
    fn reading_a_setting_as_another_type_panics() {
        let t = toml::Table::new();
        let _ = Settings::check(&t, "k", DECL).unwrap().opt_f64("count");
    }

    #[test]
    fn the_table_lists_type_default_and_unit() {
        let t = settings_table(DECL);
        assert!(
            t.contains("| `dt_s` | number | 0.5 | s | interval |"),
            "{t}"
        );
        assert!(
            t.contains("| `count` | integer ≥ 0 | 7 | – | how many |"),
            "{t}"
        );
    }
}

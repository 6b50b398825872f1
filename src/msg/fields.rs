//! The field layout of every message as data: a flat list of named scalar
//! fields (offset, scalar type, shape).
//!
//! Each struct declares its fields once, right after its definition, with
//! [`msg_fields!`]: only the names, in declaration order. Offsets come from
//! `offset_of!`, scalar types and shapes from the Rust field types, nested
//! structs (`header`, `nav`) are flattened to dotted names (`nav.header.t_s`).
//! The list is the single source of the MCAP schema JSON, of `railnav mcap
//! dump`, and of the C header and Python module checks
//! (`tests/channel_layout.rs`). The tests below check that every list tiles
//! its struct exactly, so a field missing from a declaration fails them.

/// Scalar type of a field element.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scalar {
    U8,
    U16,
    U32,
    U64,
    F64,
    /// NUL-padded UTF-8 text stored in a `u8` array.
    Utf8,
}

impl Scalar {
    pub fn size(self) -> usize {
        match self {
            Scalar::U8 | Scalar::Utf8 => 1,
            Scalar::U16 => 2,
            Scalar::U32 => 4,
            Scalar::U64 | Scalar::F64 => 8,
        }
    }
    /// Name used in the schema JSON (and numpy-like consumers).
    pub fn name(self) -> &'static str {
        match self {
            Scalar::U8 => "u8",
            Scalar::U16 => "u16",
            Scalar::U32 => "u32",
            Scalar::U64 => "u64",
            Scalar::F64 => "f64",
            Scalar::Utf8 => "utf8",
        }
    }
}

/// One named field of a flattened message struct.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldDesc {
    /// Dotted path, e.g. `header.t_s`, `nav.lat_rad`.
    pub name: String,
    pub scalar: Scalar,
    /// Byte offset from the start of the message.
    pub offset: usize,
    /// Array shape, row-major as declared in Rust/C (`[]` = scalar).
    pub shape: Vec<usize>,
}

impl FieldDesc {
    pub fn count(&self) -> usize {
        self.shape.iter().product()
    }
    pub fn size(&self) -> usize {
        self.count() * self.scalar.size()
    }
    /// Padding fields (`_pad`, `_pad2`): part of the layout, not of the data.
    pub fn is_padding(&self) -> bool {
        self.name.rsplit('.').next().unwrap_or("").starts_with('_')
    }
}

/// A type that can describe itself as flat named fields.
pub trait FieldLayout {
    /// Appends the fields of a value of this type stored at byte `offset`
    /// under the dotted `name` (`""` for a whole message).
    fn push_fields(out: &mut Vec<FieldDesc>, name: &str, offset: usize);
}

/// A scalar or a (nested) fixed array of scalars: one field.
pub trait Elem {
    const SCALAR: Scalar;
    /// Appends the array dimensions, outermost first (none for a scalar).
    fn push_shape(shape: &mut Vec<usize>);
}

macro_rules! scalar_elems {
    ($($t:ty => $s:ident),*) => {
        $(impl Elem for $t {
            const SCALAR: Scalar = Scalar::$s;
            fn push_shape(_: &mut Vec<usize>) {}
        })*
    };
}
scalar_elems!(u8 => U8, u16 => U16, u32 => U32, u64 => U64, f64 => F64);

impl<T: Elem, const N: usize> Elem for [T; N] {
    const SCALAR: Scalar = T::SCALAR;
    fn push_shape(shape: &mut Vec<usize>) {
        shape.push(N);
        T::push_shape(shape);
    }
}

impl<T: Elem> FieldLayout for T {
    fn push_fields(out: &mut Vec<FieldDesc>, name: &str, offset: usize) {
        let mut shape = Vec::new();
        T::push_shape(&mut shape);
        out.push(FieldDesc {
            name: name.to_owned(),
            scalar: T::SCALAR,
            offset,
            shape,
        });
    }
}

/// The dotted name of field `field` of a struct stored under `name`.
pub fn child_name(name: &str, field: &str) -> String {
    if name.is_empty() {
        field.to_owned()
    } else {
        format!("{name}.{field}")
    }
}

/// Appends the fields of one struct field; `_of` only names its type `F`.
pub fn push_field<S, F: FieldLayout>(
    out: &mut Vec<FieldDesc>,
    name: String,
    offset: usize,
    _of: impl Fn(&S) -> &F,
) {
    F::push_fields(out, &name, offset);
}

/// Declares the field list of a message struct (see the module docs):
/// `msg_fields!(Type { a, b, text: Utf8 })`. `name: Utf8` marks a `u8` array
/// that holds NUL-padded text.
macro_rules! msg_fields {
    ($t:ident { $($f:ident $(: $s:ident)?),* $(,)? }) => {
        impl $crate::msg::fields::FieldLayout for $t {
            fn push_fields(
                out: &mut Vec<$crate::msg::fields::FieldDesc>,
                name: &str,
                offset: usize,
            ) {
                $(
                    $crate::msg::fields::push_field(
                        out,
                        $crate::msg::fields::child_name(name, stringify!($f)),
                        offset + core::mem::offset_of!($t, $f),
                        |m: &$t| &m.$f,
                    );
                    $(out.last_mut().expect("just pushed").scalar =
                        $crate::msg::fields::Scalar::$s;)?
                )*
            }
        }
    };
}
pub(crate) use msg_fields;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::*;

    #[test]
    fn field_lists_tile_every_struct_exactly() {
        for kind in MsgKind::ALL {
            let fs = kind.fields();
            let mut end = 0;
            for f in &fs {
                assert_eq!(f.offset, end, "{kind:?}: gap or overlap before {}", f.name);
                end = f.offset + f.size();
            }
            assert_eq!(end, kind.size(), "{kind:?}: fields do not fill the struct");
        }
    }

    #[test]
    fn field_scalar_types_and_shapes_follow_the_rust_types() {
        let f = MsgKind::Health.fields();
        let pid = f.iter().find(|f| f.name == "pid").unwrap();
        assert_eq!(pid.scalar, Scalar::U32);
        assert_eq!(pid.size(), core::mem::size_of_val(&Health::default().pid));
        let stage = f.iter().find(|f| f.name == "stage").unwrap();
        assert_eq!(
            (stage.scalar, stage.shape.clone()),
            (Scalar::Utf8, vec![32])
        );
        let a = MsgKind::Accuracy.fields();
        let s = a.iter().find(|f| f.name == "sigma1_m").unwrap();
        assert_eq!(s.shape, vec![3, N_SCALES]);
        assert_eq!(s.offset, core::mem::offset_of!(AccuracyReport, sigma1_m));
        let sm = MsgKind::Smoothed.fields();
        let t = sm.iter().find(|f| f.name == "nav.header.t_s").unwrap();
        assert_eq!((t.offset, t.scalar), (8, Scalar::F64));
        let sync = sm.iter().find(|f| f.name == "nav.header.sync").unwrap();
        assert_eq!((sync.scalar, sync.shape.clone()), (Scalar::U32, vec![2]));
    }
}

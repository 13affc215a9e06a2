//! A CDR decoder driven by the committed `.msg` definitions alone (`super::idl`), for the
//! tests: what the typed codecs write must decode field for field by the definitions.

use super::cdr::{CdrError, CdrReader};
use super::idl::{Element, Multiplicity, Primitive, Registry};

/// A decoded value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// Any number (integers are exact up to 2⁵³, enough for the tests).
    Num(f64),
    /// A string.
    Str(String),
    /// An array or a sequence.
    List(Vec<Value>),
    /// A message: its fields in order.
    Struct(Vec<(String, Value)>),
}

impl Value {
    /// Field `name` of a message.
    pub fn get(&self, name: &str) -> Option<&Value> {
        match self {
            Value::Struct(fields) => fields.iter().find(|(n, _)| n == name).map(|(_, v)| v),
            _ => None,
        }
    }

    /// The elements of a list.
    pub fn list(&self) -> &[Value] {
        match self {
            Value::List(v) => v,
            _ => &[],
        }
    }

    /// A number.
    pub fn num(&self) -> f64 {
        match self {
            Value::Num(v) => *v,
            _ => f64::NAN,
        }
    }
}

/// Decodes a whole message of `type_name`; trailing bytes beyond padding are an error.
pub fn decode(type_name: &str, bytes: &[u8]) -> Result<Value, CdrError> {
    let registry = Registry::load();
    let mut r = CdrReader::new(bytes)?;
    let v = message(&registry, type_name, &mut r)?;
    r.finish()?;
    Ok(v)
}

fn message(registry: &Registry, type_name: &str, r: &mut CdrReader<'_>) -> Result<Value, CdrError> {
    let fields = registry.fields(type_name).expect("a committed type");
    let mut out = Vec::with_capacity(fields.len());
    for f in fields {
        let one = |r: &mut CdrReader<'_>| element(registry, &f.element, r);
        let v = match f.multiplicity {
            Multiplicity::Single => one(r)?,
            Multiplicity::Array(n) => Value::List((0..n).map(|_| one(r)).collect::<Result<_, _>>()?),
            Multiplicity::Sequence => {
                let n = r.count(1)?;
                Value::List((0..n).map(|_| one(r)).collect::<Result<_, _>>()?)
            }
        };
        out.push((f.name.clone(), v));
    }
    Ok(Value::Struct(out))
}

fn element(registry: &Registry, e: &Element, r: &mut CdrReader<'_>) -> Result<Value, CdrError> {
    Ok(match e {
        Element::Nested(n) => message(registry, n, r)?,
        Element::Primitive(p) => match p {
            Primitive::String => Value::Str(r.string()?.to_string()),
            Primitive::Int8 => Value::Num(f64::from(r.u8()? as i8)),
            Primitive::Uint8 | Primitive::Bool | Primitive::Byte => Value::Num(f64::from(r.u8()?)),
            Primitive::Int16 => Value::Num(f64::from(r.u16()? as i16)),
            Primitive::Uint16 => Value::Num(f64::from(r.u16()?)),
            Primitive::Int32 => Value::Num(f64::from(r.i32()?)),
            Primitive::Uint32 => Value::Num(f64::from(r.u32()?)),
            Primitive::Float32 => Value::Num(f64::from(r.f32()?)),
            Primitive::Float64 => Value::Num(r.f64()?),
            Primitive::Int64 | Primitive::Uint64 => panic!("no committed type has 64-bit integers"),
        },
    })
}

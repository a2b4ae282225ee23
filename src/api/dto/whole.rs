//! Integers as JSON Schema reads them: a number without a fractional part,
//! written `3` or `3.0` (JSON Schema's `integer` is a mathematical
//! property, not a notation). serde's integers refuse `3.0`, so every
//! integer member of a request is read with these (`#[serde(deserialize_with
//! = "whole::...")]`); a fractional or out-of-range number is still
//! refused, naming the member.

use serde::de::{self, Deserializer, Visitor};
use serde::Deserialize;

/// An integer-valued JSON number, as `i128` (wide enough for every `i64`
/// and `u64`).
struct WholeVisitor;

impl Visitor<'_> for WholeVisitor {
    type Value = i128;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("an integer")
    }

    fn visit_i64<E: de::Error>(self, v: i64) -> Result<i128, E> {
        Ok(v.into())
    }

    fn visit_u64<E: de::Error>(self, v: u64) -> Result<i128, E> {
        Ok(v.into())
    }

    fn visit_f64<E: de::Error>(self, v: f64) -> Result<i128, E> {
        // 2^64: beyond every u64, and exactly representable
        if v.is_finite() && v.fract() == 0.0 && v.abs() <= 18_446_744_073_709_551_616.0 {
            Ok(v as i128)
        } else {
            Err(E::invalid_type(de::Unexpected::Float(v), &self))
        }
    }
}

/// An integer of type `T`: `T::try_from` the whole number.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Whole<T>(pub T);

impl<'de, T: TryFrom<i128>> Deserialize<'de> for Whole<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = d.deserialize_any(WholeVisitor)?;
        T::try_from(v).map(Whole).map_err(|_| {
            de::Error::invalid_value(
                de::Unexpected::Other(&format!("integer {v}")),
                &format!("an integer in the range of {}", std::any::type_name::<T>()).as_str(),
            )
        })
    }
}

/// A required integer member.
pub fn one<'de, D: Deserializer<'de>, T: TryFrom<i128>>(d: D) -> Result<T, D::Error> {
    Whole::<T>::deserialize(d).map(|w| w.0)
}

/// An optional integer member (`null` is absent).
pub fn opt<'de, D: Deserializer<'de>, T: TryFrom<i128>>(d: D) -> Result<Option<T>, D::Error> {
    Option::<Whole<T>>::deserialize(d).map(|o| o.map(|w| w.0))
}

/// An optional array of integers.
pub fn opt_vec<'de, D: Deserializer<'de>, T: TryFrom<i128>>(
    d: D,
) -> Result<Option<Vec<T>>, D::Error> {
    Option::<Vec<Whole<T>>>::deserialize(d).map(|o| o.map(|v| v.into_iter().map(|w| w.0).collect()))
}

/// An optional integer query parameter (`limit=10` or `limit=10.0`).
pub fn query_opt<'de, D: Deserializer<'de>, T: TryFrom<i128>>(d: D) -> Result<Option<T>, D::Error> {
    let Some(text) = Option::<String>::deserialize(d)? else {
        return Ok(None);
    };
    let v = match text.trim().parse::<i128>() {
        Ok(v) => v,
        Err(_) => match text.trim().parse::<f64>() {
            Ok(f) => WholeVisitor.visit_f64(f)?,
            Err(_) => {
                return Err(de::Error::invalid_value(
                    de::Unexpected::Str(&text),
                    &"an integer",
                ))
            }
        },
    };
    T::try_from(v).map(Some).map_err(|_| {
        de::Error::invalid_value(
            de::Unexpected::Other(&format!("integer {v}")),
            &format!("an integer in the range of {}", std::any::type_name::<T>()).as_str(),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Deserialize)]
    struct T {
        #[serde(deserialize_with = "one")]
        a: i64,
        #[serde(default, deserialize_with = "opt")]
        b: Option<u32>,
        #[serde(default, deserialize_with = "opt_vec")]
        c: Option<Vec<i64>>,
    }

    #[test]
    fn integral_floats_are_integers_and_fractions_are_not() {
        let t: T = serde_json::from_str(r#"{"a": 3.0, "b": 10000.0, "c": [1, -2.0]}"#).unwrap();
        assert_eq!((t.a, t.b, t.c), (3, Some(10000), Some(vec![1, -2])));
        let t: T = serde_json::from_str(r#"{"a": -7, "b": null}"#).unwrap();
        assert_eq!((t.a, t.b, t.c), (-7, None, None));
        for bad in [
            r#"{"a": 1.5}"#,
            r#"{"a": 1, "b": -1}"#,
            r#"{"a": 1, "b": 4294967296}"#,
            r#"{"a": 1e300}"#,
            r#"{"a": "1"}"#,
            r#"{"a": 1, "c": [0.5]}"#,
        ] {
            assert!(serde_json::from_str::<T>(bad).is_err(), "{bad}");
        }
    }
}

//! Numbers in JSON: `#[serde(with = "tactile_core::serde_num")]` for `f64` fields and arrays,
//! vectors and options of them. A number that is not finite (NaN, ±infinity) is written as
//! `null` and read back as NaN: JSON has no NaN, and the servo's records carry one whenever
//! there is no target. An absent option is skipped by its field's `skip_serializing_if`, so
//! `null` never stands for `None`.
//!
//! Arrays are written as JSON arrays of any length (serde's own array support ends at 32) and
//! read back only at their exact length.

use serde::de::{DeserializeOwned, Error as _};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// An `f64` whose JSON form is a number, or `null` when it is not finite (read back as NaN).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Num(pub f64);

impl Serialize for Num {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        if self.0.is_finite() {
            s.serialize_f64(self.0)
        } else {
            s.serialize_none()
        }
    }
}

impl<'de> Deserialize<'de> for Num {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Option::<f64>::deserialize(d).map(|v| Num(v.unwrap_or(f64::NAN)))
    }
}

impl schemars::JsonSchema for Num {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "number".into()
    }
    fn inline_schema() -> bool {
        true
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        // `number` rather than `["number", "null"]`: Foxglove's schema reader wants one type
        // per field, and null only ever stands for a number that is not finite.
        schemars::json_schema!({ "type": "number" })
    }
}

/// A value made of `f64`s with a JSON form of [`Num`]s.
pub trait Floats: Sized {
    /// The JSON form.
    type Json: Serialize + DeserializeOwned;
    /// To the JSON form.
    fn to_json(&self) -> Self::Json;
    /// From the JSON form, or why it does not fit (an array of the wrong length).
    fn from_json(j: Self::Json) -> Result<Self, String>;
}

impl Floats for f64 {
    type Json = Num;
    fn to_json(&self) -> Num {
        Num(*self)
    }
    fn from_json(j: Num) -> Result<Self, String> {
        Ok(j.0)
    }
}

impl<T: Floats, const N: usize> Floats for [T; N] {
    type Json = Vec<T::Json>;
    fn to_json(&self) -> Self::Json {
        self.iter().map(T::to_json).collect()
    }
    fn from_json(j: Self::Json) -> Result<Self, String> {
        let len = j.len();
        let items = j
            .into_iter()
            .map(T::from_json)
            .collect::<Result<Vec<T>, String>>()?;
        <[T; N]>::try_from(items).map_err(|_| format!("an array of {len} entries, not {N}"))
    }
}

impl<T: Floats> Floats for Vec<T> {
    type Json = Vec<T::Json>;
    fn to_json(&self) -> Self::Json {
        self.iter().map(T::to_json).collect()
    }
    fn from_json(j: Self::Json) -> Result<Self, String> {
        j.into_iter().map(T::from_json).collect()
    }
}

impl<T: Floats> Floats for Option<T> {
    type Json = Option<T::Json>;
    fn to_json(&self) -> Self::Json {
        self.as_ref().map(T::to_json)
    }
    fn from_json(j: Self::Json) -> Result<Self, String> {
        j.map(T::from_json).transpose()
    }
}

/// Serialise `v` with non-finite numbers as `null`.
pub fn serialize<S: Serializer, T: Floats>(v: &T, s: S) -> Result<S::Ok, S::Error> {
    v.to_json().serialize(s)
}

/// Deserialise `T`, `null` as NaN.
pub fn deserialize<'de, D: Deserializer<'de>, T: Floats>(d: D) -> Result<T, D::Error> {
    T::from_json(T::Json::deserialize(d)?).map_err(D::Error::custom)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Serialize, Deserialize, PartialEq)]
    struct T {
        #[serde(with = "super")]
        x: f64,
        #[serde(with = "super")]
        rows: [[f64; 2]; 40],
    }

    #[test]
    fn non_finite_numbers_are_null_and_arrays_keep_their_length() {
        let mut t = T {
            x: f64::INFINITY,
            rows: [[0.5, -1.0]; 40],
        };
        t.rows[3][1] = f64::NAN;
        let text = serde_json::to_string(&t).expect("json");
        assert!(
            text.starts_with(r#"{"x":null,"rows":[[0.5,-1.0],"#),
            "{text}"
        );
        let back: T = serde_json::from_str(&text).expect("back");
        assert!(back.x.is_nan() && back.rows[3][1].is_nan());
        assert_eq!(back.rows[4], [0.5, -1.0]);
        let short = text.replacen("[0.5,-1.0],", "", 1);
        let err = serde_json::from_str::<T>(&short).expect_err("39 rows");
        assert!(err.to_string().contains("39 entries, not 40"), "{err}");
    }
}

//! RTDE value types and values: the ten wire types and their big-endian encodings.
//!
//! Sizes and names follow UR's RTDE guide ("Data types") and the two reference clients:
//! `UniversalRobots/RTDE_Python_Client_Library` `rtde/serialize.py` (`unpack_recipe` maps
//! each type name to a `struct` code: `d`, `Q`, `I`, `i`, `B`, `?`, three or six `d`, six
//! `i` or `I`) and `UniversalRobots/Universal_Robots_Client_Library`
//! `src/rtde/data_package.cpp`. A BOOL is one byte; like Python's `?` any non-zero byte
//! reads as `true`, and `true` is written as `1`.
//!
//! Pure: no I/O.

use std::fmt;

/// One of the RTDE wire types.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ValueType {
    /// IEEE 754 binary64.
    Double,
    /// Unsigned 64-bit integer.
    Uint64,
    /// Unsigned 32-bit integer.
    Uint32,
    /// Signed 32-bit integer.
    Int32,
    /// Unsigned 8-bit integer.
    Uint8,
    /// One byte, 0 = false.
    Bool,
    /// Three doubles.
    Vector3d,
    /// Six doubles.
    Vector6d,
    /// Six signed 32-bit integers.
    Vector6Int32,
    /// Six unsigned 32-bit integers.
    Vector6Uint32,
}

impl ValueType {
    /// Every type, for tests and tables.
    pub const ALL: [Self; 10] = [
        Self::Double,
        Self::Uint64,
        Self::Uint32,
        Self::Int32,
        Self::Uint8,
        Self::Bool,
        Self::Vector3d,
        Self::Vector6d,
        Self::Vector6Int32,
        Self::Vector6Uint32,
    ];

    /// The name the controller uses in setup answers (`"VECTOR6D"`).
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            Self::Double => "DOUBLE",
            Self::Uint64 => "UINT64",
            Self::Uint32 => "UINT32",
            Self::Int32 => "INT32",
            Self::Uint8 => "UINT8",
            Self::Bool => "BOOL",
            Self::Vector3d => "VECTOR3D",
            Self::Vector6d => "VECTOR6D",
            Self::Vector6Int32 => "VECTOR6INT32",
            Self::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    /// The type of a controller type name, if it is one (exact, upper case).
    #[must_use]
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.name() == name)
    }

    /// Bytes one value of this type takes on the wire.
    #[must_use]
    pub const fn size_bytes(self) -> usize {
        match self {
            Self::Double | Self::Uint64 => 8,
            Self::Uint32 | Self::Int32 => 4,
            Self::Uint8 | Self::Bool => 1,
            Self::Vector3d => 24,
            Self::Vector6d => 48,
            Self::Vector6Int32 | Self::Vector6Uint32 => 24,
        }
    }

    /// The value a controller reports when it has nothing better: zero of the type.
    #[must_use]
    pub const fn zero(self) -> Value {
        match self {
            Self::Double => Value::Double(0.0),
            Self::Uint64 => Value::Uint64(0),
            Self::Uint32 => Value::Uint32(0),
            Self::Int32 => Value::Int32(0),
            Self::Uint8 => Value::Uint8(0),
            Self::Bool => Value::Bool(false),
            Self::Vector3d => Value::Vector3d([0.0; 3]),
            Self::Vector6d => Value::Vector6d([0.0; 6]),
            Self::Vector6Int32 => Value::Vector6Int32([0; 6]),
            Self::Vector6Uint32 => Value::Vector6Uint32([0; 6]),
        }
    }
}

impl fmt::Display for ValueType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One typed RTDE value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    /// DOUBLE.
    Double(f64),
    /// UINT64.
    Uint64(u64),
    /// UINT32.
    Uint32(u32),
    /// INT32.
    Int32(i32),
    /// UINT8.
    Uint8(u8),
    /// BOOL.
    Bool(bool),
    /// VECTOR3D.
    Vector3d([f64; 3]),
    /// VECTOR6D.
    Vector6d([f64; 6]),
    /// VECTOR6INT32.
    Vector6Int32([i32; 6]),
    /// VECTOR6UINT32.
    Vector6Uint32([u32; 6]),
}

impl Value {
    /// The wire type of this value.
    #[must_use]
    pub const fn value_type(&self) -> ValueType {
        match self {
            Self::Double(_) => ValueType::Double,
            Self::Uint64(_) => ValueType::Uint64,
            Self::Uint32(_) => ValueType::Uint32,
            Self::Int32(_) => ValueType::Int32,
            Self::Uint8(_) => ValueType::Uint8,
            Self::Bool(_) => ValueType::Bool,
            Self::Vector3d(_) => ValueType::Vector3d,
            Self::Vector6d(_) => ValueType::Vector6d,
            Self::Vector6Int32(_) => ValueType::Vector6Int32,
            Self::Vector6Uint32(_) => ValueType::Vector6Uint32,
        }
    }

    /// Appends the big-endian encoding.
    pub fn encode(&self, out: &mut Vec<u8>) {
        match self {
            Self::Double(v) => out.extend_from_slice(&v.to_be_bytes()),
            Self::Uint64(v) => out.extend_from_slice(&v.to_be_bytes()),
            Self::Uint32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Self::Int32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Self::Uint8(v) => out.push(*v),
            Self::Bool(v) => out.push(u8::from(*v)),
            Self::Vector3d(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Self::Vector6d(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Self::Vector6Int32(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Self::Vector6Uint32(v) => {
                v.iter()
                    .for_each(|x| out.extend_from_slice(&x.to_be_bytes()));
            }
        }
    }

    /// Decodes one value of type `ty` from the front of `bytes`; `None` if too short.
    /// Returns the value and the bytes it took.
    #[must_use]
    pub fn decode(ty: ValueType, bytes: &[u8]) -> Option<(Self, usize)> {
        let n = ty.size_bytes();
        let b = bytes.get(..n)?;
        let value = match ty {
            ValueType::Double => Self::Double(f64::from_be_bytes(arr8(b, 0))),
            ValueType::Uint64 => Self::Uint64(u64::from_be_bytes(arr8(b, 0))),
            ValueType::Uint32 => Self::Uint32(u32::from_be_bytes(arr4(b, 0))),
            ValueType::Int32 => Self::Int32(i32::from_be_bytes(arr4(b, 0))),
            ValueType::Uint8 => Self::Uint8(b[0]),
            ValueType::Bool => Self::Bool(b[0] != 0),
            ValueType::Vector3d => {
                Self::Vector3d(std::array::from_fn(|i| f64::from_be_bytes(arr8(b, 8 * i))))
            }
            ValueType::Vector6d => {
                Self::Vector6d(std::array::from_fn(|i| f64::from_be_bytes(arr8(b, 8 * i))))
            }
            ValueType::Vector6Int32 => {
                Self::Vector6Int32(std::array::from_fn(|i| i32::from_be_bytes(arr4(b, 4 * i))))
            }
            ValueType::Vector6Uint32 => {
                Self::Vector6Uint32(std::array::from_fn(|i| u32::from_be_bytes(arr4(b, 4 * i))))
            }
        };
        Some((value, n))
    }

    /// The value as a double, if it is a DOUBLE.
    #[must_use]
    pub const fn as_f64(&self) -> Option<f64> {
        match self {
            Self::Double(v) => Some(*v),
            _ => None,
        }
    }

    /// The value as six doubles, if it is a VECTOR6D.
    #[must_use]
    pub const fn as_vector6d(&self) -> Option<[f64; 6]> {
        match self {
            Self::Vector6d(v) => Some(*v),
            _ => None,
        }
    }

    /// The value as a signed integer, if it is an INT32.
    #[must_use]
    pub const fn as_i32(&self) -> Option<i32> {
        match self {
            Self::Int32(v) => Some(*v),
            _ => None,
        }
    }

    /// The value as an unsigned 32-bit integer, if it is a UINT32.
    #[must_use]
    pub const fn as_u32(&self) -> Option<u32> {
        match self {
            Self::Uint32(v) => Some(*v),
            _ => None,
        }
    }
}

/// `b[at..at + 8]` as an array; the caller has checked the length.
fn arr8(b: &[u8], at: usize) -> [u8; 8] {
    std::array::from_fn(|i| b.get(at + i).copied().unwrap_or(0))
}

/// `b[at..at + 4]` as an array; the caller has checked the length.
fn arr4(b: &[u8], at: usize) -> [u8; 4] {
    std::array::from_fn(|i| b.get(at + i).copied().unwrap_or(0))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(ty: ValueType) -> Value {
        match ty {
            ValueType::Double => Value::Double(-1.5),
            ValueType::Uint64 => Value::Uint64(0x0102_0304_0506_0708),
            ValueType::Uint32 => Value::Uint32(0xDEAD_BEEF),
            ValueType::Int32 => Value::Int32(-2),
            ValueType::Uint8 => Value::Uint8(200),
            ValueType::Bool => Value::Bool(true),
            ValueType::Vector3d => Value::Vector3d([1.0, -2.0, 3.5]),
            ValueType::Vector6d => Value::Vector6d([0.1, 0.2, 0.3, -0.4, 0.5, 6.0]),
            ValueType::Vector6Int32 => Value::Vector6Int32([1, -1, 2, -2, i32::MAX, i32::MIN]),
            ValueType::Vector6Uint32 => Value::Vector6Uint32([0, 1, 2, 3, 4, u32::MAX]),
        }
    }

    #[test]
    fn every_type_round_trips_with_its_documented_size() {
        for ty in ValueType::ALL {
            let v = sample(ty);
            let mut out = Vec::new();
            v.encode(&mut out);
            assert_eq!(out.len(), ty.size_bytes(), "{ty}");
            assert_eq!(Value::decode(ty, &out), Some((v, ty.size_bytes())), "{ty}");
            assert_eq!(ValueType::from_name(ty.name()), Some(ty));
            assert_eq!(ty.zero().value_type(), ty);
        }
    }

    #[test]
    fn encodings_are_big_endian() {
        let mut out = Vec::new();
        Value::Int32(-2).encode(&mut out);
        Value::Uint32(0x0102_0304).encode(&mut out);
        Value::Double(1.0).encode(&mut out);
        Value::Bool(true).encode(&mut out);
        assert_eq!(
            out,
            [
                0xFF, 0xFF, 0xFF, 0xFE, 1, 2, 3, 4, 0x3F, 0xF0, 0, 0, 0, 0, 0, 0, 1
            ]
        );
    }

    #[test]
    fn short_input_decodes_to_none_and_any_nonzero_byte_is_true() {
        assert_eq!(Value::decode(ValueType::Vector6d, &[0; 47]), None);
        assert_eq!(Value::decode(ValueType::Uint8, &[]), None);
        assert_eq!(
            Value::decode(ValueType::Bool, &[7]),
            Some((Value::Bool(true), 1))
        );
        assert_eq!(ValueType::from_name("double"), None);
    }
}

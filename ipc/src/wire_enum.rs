//! [`wire_enum!`]: the `#[repr(u32)]` enums whose values cross shared memory as `u32`.

/// Declares a `#[repr(u32)]` enum with each variant's wire value and stable name, and
/// generates `COUNT`, `ALL` (declaration order), `from_wire` (`None` for an unknown value)
/// and `name`, so no enum of the contract spells them out by hand.
#[macro_export]
macro_rules! wire_enum {
    (
        $(#[$meta:meta])*
        pub enum $name:ident {
            $( $(#[$vmeta:meta])* $variant:ident = $value:literal => $text:literal ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        #[repr(u32)]
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        pub enum $name {
            $( $(#[$vmeta])* $variant = $value ),+
        }

        impl $name {
            /// Number of variants.
            pub const COUNT: usize = [$($value as u32),+].len();

            /// Every variant, in declaration order.
            pub const ALL: [$name; Self::COUNT] = [$(Self::$variant),+];

            /// Decodes the wire value, `None` for one this contract does not define.
            pub fn from_wire(value: u32) -> Option<Self> {
                match value {
                    $( $value => Some(Self::$variant), )+
                    _ => None,
                }
            }

            /// Short stable name, for logs and `--json`.
            pub fn name(self) -> &'static str {
                match self {
                    $( Self::$variant => $text ),+
                }
            }
        }
    };
}

#[cfg(test)]
mod tests {
    crate::wire_enum! {
        /// A test enum.
        pub enum Colour {
            /// Red.
            Red = 1 => "red",
            /// Blue.
            Blue = 4 => "blue",
        }
    }

    #[test]
    fn every_variant_round_trips_and_unknown_values_are_none() {
        assert_eq!(Colour::COUNT, 2);
        for c in Colour::ALL {
            assert_eq!(Colour::from_wire(c as u32), Some(c));
        }
        assert_eq!(Colour::from_wire(2), None);
        assert_eq!(Colour::Blue.name(), "blue");
    }
}

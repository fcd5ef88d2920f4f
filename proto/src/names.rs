//! The names of an enum's variants, as command lines, files and JSON spell them, written once:
//! [`named!`](crate::named) gives an enum `ALL` (in table order), `name`, `Display`, and a
//! `FromStr` whose error lists the names allowed.

/// `named!(Type, UnknownType, "what", [Variant => "name", ...])`: `Type::ALL`, `Type::name`,
/// `Display` and `FromStr` for `Type`, and the error `UnknownType(String)` that says
/// ``unknown what `x` (allowed: name, ...)``.
#[macro_export]
macro_rules! named {
    ($ty:ident, $unknown:ident, $what:literal, [$($variant:ident => $name:literal),+ $(,)?]) => {
        impl $ty {
            /// Every variant, in the order tables list them.
            pub const ALL: [$ty; [$($name),+].len()] = [$($ty::$variant),+];

            /// The name used on command lines, in files and in JSON.
            pub fn name(self) -> &'static str {
                match self {
                    $($ty::$variant => $name),+
                }
            }
        }

        impl ::std::fmt::Display for $ty {
            fn fmt(&self, f: &mut ::std::fmt::Formatter<'_>) -> ::std::fmt::Result {
                f.write_str(self.name())
            }
        }

        #[doc = concat!("A ", $what, " name that is not one of [`", stringify!($ty), "::ALL`].")]
        #[derive(Debug, Clone, PartialEq, Eq)]
        pub struct $unknown(pub String);

        impl ::std::fmt::Display for $unknown {
            fn fmt(&self, f: &mut ::std::fmt::Formatter<'_>) -> ::std::fmt::Result {
                let names = [$($name),+].join(", ");
                write!(f, "unknown {} `{}` (allowed: {names})", $what, self.0)
            }
        }

        impl ::std::error::Error for $unknown {}

        impl ::std::str::FromStr for $ty {
            type Err = $unknown;
            fn from_str(s: &str) -> Result<Self, Self::Err> {
                $ty::ALL
                    .into_iter()
                    .find(|k| k.name() == s)
                    .ok_or_else(|| $unknown(s.to_string()))
            }
        }
    };
}

//! A version's Co-Simulation states as bits, so that the states a function may be called in are
//! a mask: the [`States`] of [`super::instance::Version::State`], declared with [`states!`] in
//! [`super::fmi2`] and [`super::fmi3`].

use std::fmt;

/// A version's Co-Simulation states, each a distinct bit, so that a function's allowed states
/// are a mask (declared with [`states!`]).
pub trait States: Copy + Eq + fmt::Debug + 'static {
    /// Every state, in the order of their bits.
    const ALL: &'static [Self];
    fn bit(self) -> u8;
    /// The state whose bit is `b` (a state image stores the bit).
    fn from_bit(b: u8) -> Option<Self> {
        Self::ALL.iter().copied().find(|&s| s.bit() == b)
    }
}

/// Declares a version's states as an enum whose variants are the bits 1, 2, 4, … in the order
/// given, with its [`States`] and a `const fn bit` for the masks.
macro_rules! states {
    ($(#[$doc:meta])* pub enum $name:ident { $($state:ident),+ $(,)? }) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        #[repr(u8)]
        pub enum $name {
            $($state),+
        }

        impl $name {
            /// The state's bit in a mask of states.
            pub const fn bit(self) -> u8 {
                1 << self as u8
            }
        }

        impl $crate::fmi::states::States for $name {
            const ALL: &'static [Self] = &[$($name::$state),+];
            fn bit(self) -> u8 {
                $name::bit(self)
            }
        }
    };
}
pub(crate) use states;

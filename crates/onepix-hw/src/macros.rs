//! Declarations shared by the command modules.

macro_rules! write_command {
    ($(#[$doc:meta])* $ty:ident, $id:expr, $name:expr) => {
        impl $crate::protocol::Request for $ty {
            type Response = ();
            fn command(&self) -> u16 {
                $id
            }
            fn name(&self) -> &'static str {
                $name
            }
            fn is_read(&self) -> bool {
                false
            }
            fn payload(&self) -> Vec<u8> {
                self.bytes()
            }
            fn parse_response(&self, _data: &[u8]) -> Result<(), $crate::error::ProtocolError> {
                Ok(())
            }
        }
    };
}

macro_rules! read_byte_command {
    ($(#[$doc:meta])* $ty:ident, $id:expr, $name:expr) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        pub struct $ty;
        impl $crate::protocol::Request for $ty {
            type Response = u8;
            fn command(&self) -> u16 {
                $id
            }
            fn name(&self) -> &'static str {
                $name
            }
            fn is_read(&self) -> bool {
                true
            }
            fn payload(&self) -> Vec<u8> {
                Vec::new()
            }
            fn parse_response(&self, data: &[u8]) -> Result<u8, $crate::error::ProtocolError> {
                $crate::protocol::need(data, 1, "1 status byte")?;
                Ok(data[0])
            }
        }
    };
}

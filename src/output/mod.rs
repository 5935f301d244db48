pub mod avi;
pub mod overlay;
pub mod sheet;
pub mod record;

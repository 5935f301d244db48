pub mod arkit;
pub mod avi;
pub mod overlay;
pub mod record;
pub mod sheet;
pub mod track;
pub mod vmc;

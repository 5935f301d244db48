pub mod avi;
pub mod osf;
pub mod overlay;
pub mod record;
pub mod sheet;
pub mod track;

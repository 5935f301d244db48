pub mod avi;

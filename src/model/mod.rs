//! Robot models: the `RobotModel` trait, the book's two-link arm (ch. 5), serial chains from URDF.

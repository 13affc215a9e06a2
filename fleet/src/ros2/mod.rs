//! The ROS 2 face (`docs/ros2.md`): rmw_zenoh's protocol spoken on the fleet process's own
//! Zenoh session, no ROS install needed: the map out as `grid_map_msgs/GridMap` and
//! `nav_msgs/OccupancyGrid`, ROS 2 images and poses in to the daemon.

pub mod camera;
pub mod cdr;
pub mod cost;
#[cfg(test)]
mod dynamic;
pub mod face;
pub mod grid_map;
pub mod idl;
pub mod messages;
pub mod rmw;
pub mod settings;
pub mod tf;

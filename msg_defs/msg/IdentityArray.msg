std_msgs/Header header
Identity[] identities

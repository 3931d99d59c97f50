std_msgs/Header header
PersonHeight[] heights

# Parameters of the knowledge server (rlks-knowledge-server):
#   rlks-knowledge-server --ros-args --params-file rlks_ros/params/knowledge_server.yaml
# The knowledge comes from knowledge_file, else source_bag (`rlks launch` builds a file by
# simulation when neither is given).
/**:
  ros__parameters:
    knowledge_file: ""        # npz written by KnowledgeSource.save
    source_bag: ""            # MCAP bag of a source session (rlks session --target-weight 0.10 ...)
    save_to: ""               # write the knowledge to this npz too

# Parameters of the knowledge server (rlks-knowledge-server):
#   rlks-knowledge-server --ros-args --params-file rlks_ros/params/knowledge_server.yaml
# The knowledge comes from knowledge_file, else source_bag, else a simulation of the source subject.
/**:
  ros__parameters:
    knowledge_file: ""        # npz written by PerAgentKnowledge.save
    source_bag: ""            # MCAP bag of a source session (rlks session --target-weight 0.10 ...)
    source_body_weight: 0.1   # simulated source subject
    samples: 50               # simulated source cycles (about 5 s)
    seed: 0
    save_to: ""               # write the knowledge to this npz too
